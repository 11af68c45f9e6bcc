"""Campaign throughput (issue 14's targets), every figure measured in this one run:

    python -m bench.campaign [--spec campaigns/paper_robustness.toml] [--flights 10] [--repeat 1]
                             [--full] [--out bench/campaign.json]

1. The in-process loops, in this process, no Dask: ``sim_bridge.inprocess.run`` on the spec's
   profile (the bench's ``inprocess_steps_per_s``) and the campaign's own flights flown one after
   the other with ``fly()`` (the fc's stack with the commander, recording and metrics).
2. The same ``--flights`` samples x controllers as a campaign on an embedded LocalCluster of 1 and of
   2 workers (cluster start excluded): flights/s, steps/s, the scheduling overhead; the rows of the
   two runs must be identical.
   With ``--repeat N`` the three are measured N times, interleaved, and the medians reported (a
   shared machine's load moves every figure; interleaving spreads it over all of them alike).
3. The whole spec's time as the in-process rate predicts it on 2 workers (steps per flight and
   steps/s per controller from 1.); with ``--full`` the whole spec is run and the actual time set
   against the prediction (paper_robustness: 2000 flights, tens of minutes: not while others work).

Targets: 2 workers >= 1.8 x the flights/s of 1; 1 worker >= 0.9 x the in-process steps/s; the full
run within 15 % of the prediction.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _say(text: str) -> None:
    print(text, flush=True)


def inprocess_rates(spec) -> dict:
    """sim_bridge.inprocess.run (no commander, no recording) per controller, on the profile."""
    from mavlink_tools.campaign.flight import build
    from sim_bridge.inprocess import run

    fs = spec.plan()[0]
    sc, _, _ = build(fs)
    out = {}
    for c in spec.controllers:
        try:
            tr = run(sc, controller=c, duration_s=spec.duration, record=False)
        except KeyError:  # a controller the old in-process loop does not know
            continue
        out[c] = round(tr.steps_per_s)
    return out


def stack_loop(plan) -> tuple[dict, list[dict]]:
    """Every flight of the plan with fly(), serially in this process: steps/s per controller."""
    from mavlink_tools.campaign.flight import fly

    fly(replace(plan[0], duration_s=0.1, land=False))  # imports and first-call costs out of the timing
    rows, per = [], {}
    for fs in plan:
        t0 = time.perf_counter()
        r = fly(fs)
        dt = time.perf_counter() - t0
        rows.append(r)
        s, w = per.get(fs.controller, (0, 0.0))
        per[fs.controller] = (s + r["steps"], w + dt)
    rates = {c: round(s / w) for c, (s, w) in per.items()}
    rates["all"] = round(sum(s for s, _ in per.values()) / sum(w for _, w in per.values()))
    return rates, rows


def dask_run(spec, workers: int, out: Path) -> dict:
    from mavlink_tools.campaign.api import run_campaign
    from mavlink_tools.campaign.runner import Cluster

    with Cluster(workers=workers) as cl:
        res = run_campaign(spec, out, cluster=cl, fresh=True, progress=False, report=False, say=lambda s: None)
    i = res["info"]
    return {"workers": workers, "flights": i.ran, "wall_s": round(i.wall_s, 3), "setup_s": round(i.setup_s, 2),
            "flights_per_s": round(i.ran / i.wall_s, 3), "steps_per_s": round(i.steps / i.wall_s),
            "overhead": None if i.overhead is None else round(i.overhead, 4), "batch": i.batch, "tasks": i.tasks,
            "rows": res["rows"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.campaign", description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "campaigns" / "paper_robustness.toml"))
    ap.add_argument("--flights", type=int, default=10, help="samples for the throughput runs (x controllers)")
    ap.add_argument("--repeat", type=int, default=1, help="interleaved repetitions (medians reported)")
    ap.add_argument("--full", action="store_true", help="also run the whole spec on 2 workers (long)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "campaign.json"))
    a = ap.parse_args(argv)
    from mavlink_tools.campaign.spec import load_spec

    spec = load_spec(a.spec)
    small = replace(spec, flights=a.flights)
    plan = small.plan()
    load0 = os.getloadavg()[0]
    _say(f"{spec.name}: throughput on {len(plan)} flights ({a.flights} samples x {len(spec.controllers)} "
         f"controllers, {spec.duration:g} s each + landing); load average {load0:.2f} at start")
    res: dict = {"spec": str(a.spec), "throughput_flights": len(plan)}
    res["inprocess_run_steps_per_s"] = inprocess_rates(small)
    _say(f"  sim_bridge.inprocess.run steps/s: {res['inprocess_run_steps_per_s']}")
    tmp = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    reps: list = []
    try:
        for k in range(max(1, a.repeat)):
            rates_k, rows0 = stack_loop(plan)
            runs_k = {w: dask_run(small, w, tmp / f"w{w}") for w in (1, 2)}
            reps.append((rates_k, runs_k))
            if a.repeat > 1:
                _say(f"  repeat {k + 1}: loop {rates_k['all']} steps/s, 1 w {runs_k[1]['steps_per_s']}, "
                     f"2 w {runs_k[2]['steps_per_s']}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    med = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
    rates = {c: med([r[0][c] for r in reps]) for c in reps[0][0]}
    runs = {}
    for w in (1, 2):
        pick = sorted(reps, key=lambda r: r[1][w]["steps_per_s"])[len(reps) // 2][1][w]  # the median run
        runs[w] = pick
    res["stack_loop_steps_per_s"] = rates
    _say(f"  fly() in-process loop steps/s:    {rates}")
    from mavlink_tools.campaign.flight import metric_names
    from mavlink_tools.campaign.results import result_columns

    keys = result_columns(small, metric_names()) + ["failure", "steps"]
    strip = lambda r: {k: r.get(k) for k in keys}  # noqa: E731
    same = [strip(r) for r in runs[1]["rows"]] == [strip(r) for r in runs[2]["rows"]]
    same_loop = [strip(r) for r in runs[1]["rows"]] == [strip({**r, **_cols(small, r)}) for r in rows0]
    # the flights' own speed on the worker against the same flights in this process (not overhead:
    # what a worker process costs a flight in itself)
    loop_wall = {(r["flight"], r["controller"]): r["wall_s"] for r in rows0}
    res["worker_flight_speed_vs_loop"] = round(sum(loop_wall.values()) / sum(r["wall_s"] for r in runs[1]["rows"]), 3)
    for w, r in runs.items():
        r.pop("rows")
        res[f"dask_{w}w"] = r
        _say(f"  Dask {w} worker{'s' if w > 1 else ' '}: {r['flights_per_s']:.3f} flights/s, {r['steps_per_s']} "
             f"steps/s, overhead {r['overhead']}, {r['tasks']} tasks of {r['batch']} (cluster start {r['setup_s']} s)")
    res["same_rows_1w_2w_loop"] = same and same_loop
    res["speedup_2w_over_1w"] = round(runs[2]["flights_per_s"] / runs[1]["flights_per_s"], 3)
    res["ratio_1w_to_stack_loop"] = round(runs[1]["steps_per_s"] / rates["all"], 3)
    inproc = res["inprocess_run_steps_per_s"]
    if inproc:
        mean_inproc = sum(inproc.values()) / len(inproc)
        res["ratio_1w_to_inprocess_run"] = round(runs[1]["steps_per_s"] / mean_inproc, 3)
    # 3. the whole spec, predicted from the in-process rate (per controller) on 2 workers
    steps_c: dict = {}
    for r in rows0:
        steps_c.setdefault(r["controller"], []).append(r["steps"])
    pred = sum(spec.n_samples * (sum(v) / len(v)) / rates[c] for c, v in steps_c.items()) / 2.0
    res["full_predicted_s"] = round(pred, 1)
    res["full_flights"] = spec.n_samples * len(spec.controllers)
    _say(f"  speed-up 2 w / 1 w: {res['speedup_2w_over_1w']} (target >= 1.8); 1 w / in-process fly loop: "
         f"{res['ratio_1w_to_stack_loop']} (target >= 0.9); 1 w / inprocess.run: {res.get('ratio_1w_to_inprocess_run')}")
    _say(f"  identical rows on 1 and 2 workers and in the loop: {res['same_rows_1w_2w_loop']}; a flight on a "
         f"worker runs at {res['worker_flight_speed_vs_loop']} x its speed in this process")
    _say(f"  {spec.name} ({res['full_flights']} flights) predicted on 2 workers: {pred:.0f} s ({pred / 60:.1f} min)")
    if a.full:
        out = ROOT / "out" / "campaign" / f"{spec.name}-bench"
        r = dask_run(spec, 2, out)
        r.pop("rows")
        res["full_actual"] = r
        res["full_actual_over_predicted"] = round(r["wall_s"] / pred, 3)
        _say(f"  actual: {r['wall_s']:.0f} s = {res['full_actual_over_predicted']} x the prediction (target 0.85-1.15)")
    res["load_average"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    res["date"] = time.strftime("%Y-%m-%d %H:%M:%S")
    Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    _say(f"wrote {a.out}")
    return 0


def _cols(spec, row: dict) -> dict:
    from mavlink_tools.campaign.results import flatten_sample

    s = spec.samples()[row["flight"]]
    return flatten_sample(spec, s.values)


if __name__ == "__main__":
    sys.exit(main())
