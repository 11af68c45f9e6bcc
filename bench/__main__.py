"""`make bench`: ASMC and the PID baseline side by side on every bundled scenario, the loop speeds,
one table on stdout and bench/results.json.

    python -m bench [--only NAME ...] [--no-sitl] [--repeat N] [--out bench/results.json]
                    [--param NAME=VALUE ...] [--seed N]

Every figure is measured in this run: control quality from the simulator's ground truth, speeds as
medians of ``--repeat`` runs, ratios between figures of the same run.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from bench import metrics, targets
from fc.control import CONTROLLERS as CONTROLLER_PRESETS
from sim_bridge.inprocess import run
from sim_bridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("paper_tracking", "mass_change", "noise_low", "noise_high", "disturbance", "wind_steady",
             "gusts", "motor_weak", "cg_offset", "model_mismatch", "sensor_delay", "takeoff_1m",
             "takeoff_2m5", "takeoff_10m")
CONTROLLERS = tuple(CONTROLLER_PRESETS)  # asmc, (asmc_paper,) pid, px4_hte: same inputs, same guesses
COLUMNS = metrics.KEYS
# The baselines as tuned by the same procedure as the ASMC's new parts (docs/BENCHMARKS.md, "Tuning"):
# a grid over the parameters that handle the mass / hover thrust and the attitude disturbances, on
# mass_change, disturbance, noise_low (and motor_weak, cg_offset for the attitude), within PX4's
# parameter ranges, keeping the value with the smallest mass-change dip and disturbance tilt that
# does not raise noise_low's u1_tv. The ASMC's results are its defaults. PX4's defaults are the
# parameters' own defaults (fc/control/pid.py, fc/estimation/hover_thrust.py).
TUNING: dict[str, dict[str, float]] = {
    "pid": {"MPC_Z_VEL_I_ACC": 3.0, "MC_ROLLRATE_I": 0.8, "MC_PITCHRATE_I": 0.8},
    "px4_hte": {"MPC_Z_VEL_I_ACC": 3.0, "MC_ROLLRATE_I": 0.8, "MC_PITCHRATE_I": 0.8, "HTE_HT_NOISE": 0.3},
}


def quality(names: list[str], controllers: tuple[str, ...] = CONTROLLERS, tuned: bool = True,
            params: dict | None = None, seed: int | None = None) -> dict:
    """Every controller on every scenario: the same scenario file (seed, sensors, events, initial
    mass guess) for each; metrics from ground truth. ``tuned``: the baselines with TUNING (else
    with PX4's defaults); ``params``: fc parameters for every controller (on top); ``seed``: every
    scenario's noise seed."""
    out: dict = {}
    for name in names:
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        if seed is not None:
            sc = replace(sc, seed=seed)
        row = {}
        for ctrl in controllers:
            p = {**(TUNING.get(ctrl, {}) if tuned else {}), **(params or {})}
            tr = run(sc, controller=ctrl, name=name, params=p or None)
            row[ctrl] = metrics.flight_metrics(sc, tr, ctrl)
            row[ctrl]["failsafe_names"] = sorted({n for _, n in tr.failsafes})
        out[name] = row
    return out


def inprocess_speed(repeat: int, seconds: float = 20.0) -> float:
    sc = load_scenario(ROOT / "scenarios" / "mass_change.toml")
    rates = []
    for _ in range(repeat):
        tr = run(sc, controller="asmc", duration_s=seconds, record=False)
        rates.append(tr.steps_per_s)
    return statistics.median(rates)


def mavsdk_latency(repeat: int) -> dict:
    """MAVSDK action and arm-visibility times at --speed 1, in a subprocess with a hard timeout
    (MAVSDK can block inside its C library)."""
    import subprocess

    try:
        r = subprocess.run([sys.executable, "-m", "bench.mavsdk_latency", "--repeat", str(repeat)],
                           capture_output=True, text=True, timeout=120 + 30 * repeat, cwd=ROOT)
        return json.loads(r.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError) as exc:
        return {"error": f"mavsdk latency run failed: {type(exc).__name__}"}


def fmt(v, lower_bound: bool = False) -> str:
    if v is None:
        return "-"
    if isinstance(v, list):
        return ",".join(v) if v else "-"
    s = f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}"
    return (">" + s) if lower_bound else s


def _cell(m: dict, c: str) -> str:
    return fmt(m.get(c), c in m.get("not_reached", ()))


def print_table(results: dict) -> None:
    cols = COLUMNS
    w = max(len(c) for c in cols)
    for name, row in results["scenarios"].items():
        ctrls = list(row)
        print(f"{name}")
        print("  " + f"{'':<{w}} " + " ".join(f"{c:>10}" for c in ctrls))
        for c in cols:
            print("  " + f"{c:<{w}} " + " ".join(f"{_cell(row[k], c):>10}" for k in ctrls))
    print()
    for line in targets.report(results):
        print(line)
    print()
    for section in ("loop", "gcs"):
        for k, v in results.get(section, {}).items():
            print(f"{k:<32} {fmt(v) if isinstance(v, (int, float)) else v}")


BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
TBEGIN, TEND = "<!-- targets:begin -->", "<!-- targets:end -->"


def markdown(results: dict) -> str:
    meta = results.get("meta", {})
    lines = [f"Generated by `make bench` (`python -m bench`) on {meta.get('date', '?')}, "
             f"Python {meta.get('python', '?')}, {meta.get('wall_s', '?')} s. "
             "`>x`: the band was not reached before the segment ended (x is its length). Baselines "
             + ("with PX4's default parameters." if not results.get("tuning") else
                "tuned: " + "; ".join(f"{c} " + ", ".join(f"{k} {v:g}" for k, v in p.items())
                                      for c, p in results["tuning"].items()) + "."), "",
             "| scenario | ctrl | " + " | ".join(COLUMNS) + " |", "|---|---|" + "---|" * len(COLUMNS)]
    for name, row in results["scenarios"].items():
        for ctrl, m in row.items():
            lines.append(f"| {name} | {ctrl} | " + " | ".join(_cell(m, c) for c in COLUMNS) + " |")
    for section in ("loop", "gcs"):
        vals = results.get(section, {})
        if vals:
            lines += ["", f"| {section} | value |", "|---|---|"]
            lines += [f"| `{k}` | {fmt(v) if isinstance(v, (int, float)) else v} |" for k, v in vals.items()]
    return "\n".join(lines)


def _splice(text: str, begin: str, end: str, body: str) -> str:
    if begin not in text or end not in text:
        text += f"\n{begin}\n{end}\n"
    a, b = text.index(begin) + len(begin), text.index(end)
    return text[:a] + "\n" + body + "\n" + text[b:]


def write_doc(path: Path, results: dict) -> None:
    """Rewrite the generated parts of docs/BENCHMARKS.md from this run: the tables, and the
    target-by-target verdicts (bench/targets.py) that the hand-written prose refers to."""
    text = path.read_text() if path.exists() else f"# Benchmarks\n\n{BEGIN}\n{END}\n"
    text = _splice(text, BEGIN, END, markdown(results))
    text = _splice(text, TBEGIN, TEND, "\n".join(targets.report(results, markdown=True)))
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="scenario names (default: all)")
    ap.add_argument("--controllers", nargs="*", default=None,
                    help=f"controller names (default: all: {', '.join(CONTROLLERS)})")
    ap.add_argument("--repeat", type=int, default=3, help="speed runs to take the median of")
    ap.add_argument("--no-sitl", action="store_true", help="skip the two-process SITL figures")
    ap.add_argument("--px4-defaults", action="store_true",
                    help="fly the baselines with PX4's default parameters instead of the bench's tuning")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results.json"))
    ap.add_argument("--doc", default=str(ROOT / "docs" / "BENCHMARKS.md"),
                    help="rewrite the generated tables of this file from this run ('' to skip)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="fc parameter for every flight (repeatable); the docs table is then not rewritten")
    ap.add_argument("--seed", type=int, default=None, metavar="N", help="noise seed of every scenario")
    args = ap.parse_args(argv)
    from mavlink_tools.campaign.spec import parse_param_assignments

    try:
        params = parse_param_assignments(args.param)
    except ValueError as exc:
        ap.error(str(exc))
    names = args.only or list(SCENARIOS)
    t0 = time.time()
    ctrls = tuple(args.controllers) if args.controllers else CONTROLLERS
    for c in ctrls:
        if c not in CONTROLLER_PRESETS:
            ap.error(f"unknown controller {c!r} (known: {', '.join(CONTROLLER_PRESETS)})")
    for n in names:
        if not (ROOT / "scenarios" / f"{n}.toml").exists():
            ap.error(f"unknown scenario {n!r} (known: {', '.join(SCENARIOS)})")
    results = {"scenarios": quality(names, ctrls, tuned=not args.px4_defaults, params=params, seed=args.seed),
               "loop": {},
               "tuning": {} if args.px4_defaults else {c: TUNING[c] for c in ctrls if c in TUNING}}
    loop = results["loop"]
    loop["inprocess_steps_per_s"] = round(inprocess_speed(args.repeat))
    if not args.no_sitl:
        try:
            from bench import sitl
        except ImportError:
            sitl = None
        if sitl is not None:
            loop.update(sitl.measure(repeat=args.repeat, inprocess=loop["inprocess_steps_per_s"]))
        results["gcs"] = mavsdk_latency(args.repeat)
    results["meta"] = {"python": sys.version.split()[0], "wall_s": round(time.time() - t0, 1),
                       "date": time.strftime("%Y-%m-%d %H:%M:%S"), "params": params, "seed": args.seed}
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print_table(results)
    if args.doc and not args.only and not params and args.seed is None:
        write_doc(Path(args.doc), results)
        print(f"updated {args.doc}")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
