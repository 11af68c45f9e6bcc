"""`mavtool campaign run` / `replay` as functions (the CLI and the tests call these)."""
from __future__ import annotations

import json
import time
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path

from mavlink_tools.campaign.spec import CampaignSpec, SpecError


def default_out(spec: CampaignSpec) -> Path:
    """SPEC: ``out/campaign/<spec file stem>`` (relative to the working directory)."""
    return Path("out") / "campaign" / spec.name


def _rate(spec: CampaignSpec) -> float:
    return float(spec.base.get("rate_hz", 500.0))


def check_metric(name: str, metrics: tuple[str, ...], key: str) -> None:
    if name not in metrics:
        raise SpecError(f"{key}: unknown metric {name!r} (bench metrics: {', '.join(metrics)})")


def run_campaign(spec: CampaignSpec, out_dir: Path | str, scheduler: str | None = None, workers: int | None = None,
                 fresh: bool = False, progress: bool | None = None, say=print, cluster=None,
                 report: bool = True) -> dict:
    """Fly the campaign (resuming what ``out_dir`` already holds), merge and write every output.
    Returns {"rows", "summary", "info", "complete", "replays"} (replays: the report's worst flights,
    (controller, flight, failure, SITL replay command), worst first per controller)."""
    from mavlink_tools.campaign.flight import metric_names
    from mavlink_tools.campaign.results import PartStore, flatten_sample, merge, schema
    from mavlink_tools.campaign.runner import LAND_EST_S, Cluster, Progress, RunInfo, batch_size, run_flights

    out = Path(out_dir)
    metrics = metric_names()
    check_metric(spec.report.metric, metrics, "report.metric")
    plan = spec.plan()
    store = PartStore(out, spec.digest(), str(spec.path), fresh=fresh)
    done = store.done_keys()
    todo = [f for f in plan if (f.flight, f.controller) not in done]
    info = RunInfo(total=len(plan), done_before=len(plan) - len(todo))
    sch = schema(spec, metrics)
    cols = {f.flight: flatten_sample(spec, f.sample) for f in plan}
    if info.done_before:
        say(f"resuming: {info.done_before} of {len(plan)} flights already done in {store.dir}")
    if todo:
        own = cluster is None
        cl = Cluster(scheduler, workers) if own else cluster
        with (cl if own else nullcontext(cl)):
            info.workers = cl.workers
            info.setup_s = cl.setup_s
            info.scheduler = scheduler or f"embedded LocalCluster, {info.workers} workers"
            steps = (spec.duration + (LAND_EST_S if spec.land else 0.0)) * _rate(spec)
            b = batch_size(len(todo), steps, info.workers, spec.batch)
            say(f"campaign {spec.name}: {len(todo)} flights to fly ({spec.n_samples} samples x "
                f"{len(spec.controllers)} controllers) on {info.scheduler}, {b} per task")

            def on_batch(rows: list[dict]) -> None:
                for r in rows:
                    r.update(cols[r["flight"]])
                store.write(rows, sch)

            prog = Progress(len(plan), info.done_before, progress)
            try:
                run_flights(cl, todo, b, on_batch, prog, info)
            finally:
                prog.close()
    out.mkdir(parents=True, exist_ok=True)
    rows, summ = merge(spec, store, out, metrics)
    complete = len(rows) == len(plan)
    _write_info(spec, out, info, rows, complete)
    replays: list = []
    if report:
        from mavlink_tools.campaign.report import write_report

        write_report(spec, rows, summ, out, metrics, info, replays)
    return {"rows": rows, "summary": summ, "info": info, "complete": complete, "replays": replays}


def _write_info(spec: CampaignSpec, out: Path, info, rows: list[dict], complete: bool) -> None:
    from mavlink_tools.campaign.results import failure_counts

    d = {k: v for k, v in asdict(info).items() if k not in ("lost_errors", "first_error")}
    d.update({"spec": str(spec.path), "digest": spec.digest(), "samples": spec.n_samples,
              "controllers": list(spec.controllers), "rows": len(rows), "complete": complete,
              "overhead": None if info.overhead is None else round(info.overhead, 4),
              "steps_per_s": round(info.steps / info.wall_s, 1) if info.wall_s > 0 else None,
              "failures_by_reason": failure_counts(rows, spec.controllers),
              "lost_errors": info.lost_errors[:5], "first_error": info.first_error[:2000],
              "date": time.strftime("%Y-%m-%d %H:%M:%S")})
    for k in ("wall_s", "setup_s", "compute_s", "sim_s"):
        d[k] = round(d[k], 3)
    (out / "campaign.json").write_text(json.dumps(d, indent=2) + "\n")


# -- replays ------------------------------------------------------------------------------------
def flight_spec_of(spec: CampaignSpec, flight: int, controller: str, params: dict | None = None):
    samples = spec.samples()
    if not 0 <= flight < len(samples):
        raise SpecError(f"--flight: {flight} is not a flight of this campaign (0..{len(samples) - 1})")
    if controller not in spec.controllers:
        raise SpecError(f"--controller: {controller!r} is not in campaign.controllers "
                        f"({', '.join(spec.controllers)})")
    return spec.flight_spec(samples[flight], controller, params)


def fc_params_of(fs) -> dict:
    """Every fc parameter the flight sets (what an `fc --param-file` must hold to fly it in SITL):
    FC_CTRL, ASMC_M0 from the scenario's fc.mass_guess (bench.rig sets it), then the spec's."""
    from mavlink_tools.campaign.flight import build

    sc, _, params = build(fs)
    out = {"FC_CTRL": params.pop("FC_CTRL")}
    if sc.fc.mass_guess is not None:
        out["ASMC_M0"] = sc.fc.mass_guess
    out.update(params)
    return {k: (int(v) if float(v).is_integer() else float(v)) for k, v in out.items()}


def write_replay(fs, out_dir: Path, spec_path: str = "") -> tuple[Path, str]:
    """Write the flight's exact scenario, airframe and parameter files under
    ``out_dir/replay/flight-NNNNNN/``; returns (that directory, the one-line SITL command)."""
    from mavlink_tools.campaign import tomlw
    from mavlink_tools.campaign.flight import build

    d = Path(out_dir) / "replay" / f"flight-{fs.flight:06d}"
    d.mkdir(parents=True, exist_ok=True)
    sc, believed, _ = build(fs)
    data = dict(fs.scenario)
    data.pop("duration", None)  # sim-bridge runs until stopped; the campaign flew `duration` s, then LAND
    head = (f"flight {fs.flight} of campaign {spec_path}: the exact sampled scenario (seed {fs.seed}).\n"
            f"The campaign flew the [[setpoint]]s in OFFBOARD for {fs.duration_s:g} s, then LAND.")
    (d / "scenario.toml").write_text(tomlw.dumps(data, header=head))
    air = asdict(believed)
    (d / "airframe.toml").write_text(tomlw.dumps({"vehicle": air}, header="the airframe the fc believed"))
    pf = d / f"{fs.controller}.params.toml"
    pf.write_text(tomlw.dumps(fc_params_of(fs), header=f"fc parameters of flight {fs.flight}, {fs.controller} "
                                                   "(fc --param-file: a flat NAME = value table)"))
    cmd = (f"sim-bridge --scenario {d / 'scenario.toml'} --speed 1 & "
           f"fc --sitl --airframe {d / 'airframe.toml'} --param-file {pf}")
    return d, cmd


def replay(spec: CampaignSpec, flight: int, controller: str, csv: str | None = None,
           figures: str | None = None) -> dict:
    """Fly one campaign flight again in-process (bit for bit), optionally writing its trace as CSV and
    the paper's figures. Returns the result row (with ``trace``)."""
    from mavlink_tools.campaign.flight import fly

    fs = flight_spec_of(spec, flight, controller)
    row = fly(fs, keep_trace=True)
    tr = row["trace"]
    if csv:
        tr.to_csv(csv)
    if figures:
        from mavlink_tools.plot import plot_flight

        plot_flight(tr.fc, tr.truth, figures, title=f"{spec.name} flight {flight}, {controller}")
    return row
