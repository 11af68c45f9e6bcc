"""`make bench`: ASMC and the PID baseline side by side on every bundled scenario, the loop speeds,
one table on stdout and bench/results.json.

    python -m bench [--only NAME ...] [--no-sitl] [--repeat N] [--out bench/results.json]

Every figure is measured in this run: control quality from the simulator's ground truth, speeds as
medians of ``--repeat`` runs, ratios between figures of the same run.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from bench import metrics
from sim_bridge.inprocess import run
from sim_bridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("paper_tracking", "mass_change", "noise_low", "noise_high", "disturbance")
COLUMNS = ("alt_rmse_m", "att_rmse_deg", "settle_s", "dip_m", "mass_t2pct_s", "mass_err_pct", "u1_tv")


def quality(names: list[str]) -> dict:
    out: dict = {}
    for name in names:
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        mass_ev, force_ev, sp_t = metrics.scenario_events(sc)
        row = {}
        for ctrl in ("asmc", "pid"):
            tr = run(sc, controller=ctrl, name=name)
            row[ctrl] = metrics.compute(tr.fc, tr.truth, mass_ev, force_ev, sp_t,
                                        has_mass_estimate=(ctrl == "asmc"),
                                        takeoff_alt_m=metrics.takeoff_altitude(sc))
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


def fmt(v) -> str:
    if v is None:
        return "-"
    return f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}"


def print_table(results: dict) -> None:
    head = f"{'scenario':<15} {'ctrl':<5} " + " ".join(f"{c:>13}" for c in COLUMNS)
    print(head)
    print("-" * len(head))
    for name, row in results["scenarios"].items():
        for ctrl in ("asmc", "pid"):
            m = row[ctrl]
            print(f"{name:<15} {ctrl:<5} " + " ".join(f"{fmt(m[c]):>13}" for c in COLUMNS))
    print()
    for section in ("loop", "gcs"):
        for k, v in results.get(section, {}).items():
            print(f"{k:<32} {fmt(v) if isinstance(v, (int, float)) else v}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="scenario names (default: all)")
    ap.add_argument("--repeat", type=int, default=3, help="speed runs to take the median of")
    ap.add_argument("--no-sitl", action="store_true", help="skip the two-process SITL figures")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results.json"))
    args = ap.parse_args(argv)
    names = args.only or list(SCENARIOS)
    t0 = time.time()
    results = {"scenarios": quality(names), "loop": {}}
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
                       "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print_table(results)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
