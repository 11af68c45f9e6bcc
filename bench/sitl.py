"""Two-process SITL figures for `make bench`: real `sim-bridge` + `fc --sitl` over UDP on 127.0.0.1.

- ``lockstep_steps_per_s``: a 60 s flight at 500 Hz in lockstep as fast as possible (armed, taken
  off to 1 m by a pymavlink client, which then lets go so that only the two processes run), from
  the fc's own step counter (first to last sample); median of ``repeat`` runs.
- ``lockstep_vs_inprocess``: that, divided by the in-process loop's steps/s of the same bench run.
- ``latency_us_p50`` / ``latency_us_p99``: inside the fc, HIL_SENSOR received to
  HIL_ACTUATOR_CONTROLS sent (the median run's).
- ``rt_lateness_us_p50`` / ``rt_lateness_us_p99`` / ``rt_missed_pct``: ``--realtime`` at 500 Hz for 10 s.
- ``logging_overhead_pct``: lockstep steps/s without logging vs. with ``--log-dir``, same runs.
"""
from __future__ import annotations

import json
import statistics
import tempfile
from pathlib import Path

from mavlink_tools.client import Vehicle
from mavlink_tools.launch import SitlStack, repo_root

SCENARIO = str(repo_root() / "scenarios" / "mass_change.toml")


def _take_off(stack: SitlStack) -> None:
    v = Vehicle(stack.gcs_url, timeout=20.0)
    try:
        v.connect()
        v.param_set("NAV_DLL_ACT", 0)  # the client lets go after take-off: no link-loss failsafe
        v.wait(lambda: v.state.armable, timeout=30.0, what="pre-arm checks")
        v.arm()
        v.takeoff(1.0)
    finally:
        v.close()


def _lockstep_run(duration_s: float, log: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        args = ["--quiet", "--stats-file", str(stats)]
        stack = SitlStack(scenario=SCENARIO, speed=0.0, duration_s=duration_s, fc_args=args,
                          sim_args=["--quiet"], log_dir=str(Path(tmp) / "logs") if log else None)
        with stack:
            _take_off(stack)
            stack.wait_sim(timeout_s=duration_s * 2 + 60)
        return json.loads(stats.read_text())


def _realtime_run(duration_s: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        stack = SitlStack(scenario=SCENARIO, realtime=True, duration_s=duration_s,
                          fc_args=["--quiet", "--stats-file", str(stats)], sim_args=["--quiet"])
        with stack:
            _take_off(stack)
            stack.wait_sim(timeout_s=duration_s + 30)
        return json.loads(stats.read_text())


def measure(repeat: int = 3, inprocess: float | None = None, duration_s: float = 60.0) -> dict:
    plain = [_lockstep_run(duration_s, log=False) for _ in range(repeat)]
    logged = [_lockstep_run(duration_s, log=True) for _ in range(repeat)]
    sps = [s["steps_per_s"] for s in plain]
    sps_log = [s["steps_per_s"] for s in logged]
    med = statistics.median(sps)
    mid = sorted(plain, key=lambda s: s["steps_per_s"])[len(plain) // 2]
    rt = _realtime_run(10.0)["realtime"]
    out = {
        "lockstep_steps_per_s": round(med),
        "lockstep_steps_per_s_logging": round(statistics.median(sps_log)),
        "logging_overhead_pct": round(100.0 * (1.0 - statistics.median(sps_log) / med), 2),
        "latency_us_p50": mid["latency_us"]["p50"],
        "latency_us_p99": mid["latency_us"]["p99"],
        "rt_lateness_us_p50": rt["lateness_us"]["p50"],
        "rt_lateness_us_p99": rt["lateness_us"]["p99"],
        "rt_missed_pct": round(rt["missed_pct"], 3),
    }
    if inprocess:
        out["lockstep_vs_inprocess"] = round(med / inprocess, 3)
    return out


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(measure(repeat=1), indent=1))
