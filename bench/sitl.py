"""Two-process SITL figures for `make bench`: real `sim-bridge` + `fc --sitl` over UDP on 127.0.0.1.

- ``lockstep_steps_per_s``: a 60 s flight at 500 Hz in lockstep as fast as possible (armed, taken
  off to 1 m by a pymavlink client, which then lets go so that only the two processes run), from
  the fc's own step counter (first to last sample); median of ``repeat`` runs.
- ``lockstep_vs_inprocess``: that, divided by the in-process loop's steps/s of the same bench run.
- ``latency_us_p50`` / ``latency_us_p99``: inside the fc, HIL_SENSOR received to
  HIL_ACTUATOR_CONTROLS sent (the median run's).
- ``rt_lateness_us_p50`` / ``rt_lateness_us_p99`` / ``rt_missed_pct``: ``--realtime`` at 500 Hz for 10 s.
- ``logging_overhead_pct``: lockstep steps/s with logging against without, within the same run
  (``fc --log-ab``: the log is on in every other 0.1 s window of wall time; this VM drifts more
  from run to run than logging costs), median of ``repeat`` runs; ``lockstep_steps_per_s_logging``
  the logging windows' steps/s.
- ``lockstep_cpu``: where the lockstep runs put the two processes. By default (``cpu="auto"``) both
  on one CPU (the lowest this process may use), as ``taskset -c N`` would (docs/SITL.md
  "Performance"): lockstep is strictly serial, so one CPU loses no parallelism, and on this kind of
  VM a wake-up across CPUs costs more than the whole step. ``lockstep_steps_per_s_unpinned`` is the
  same flight left to the scheduler (median of ``repeat`` runs), ``lockstep_pinning_gain`` the ratio.
- The limit, measured in the same run, each round interleaved with the lockstep runs (bench/limit.py):
  ``udp_pingpong_rt_per_s`` (a bare UDP ping-pong between two processes pinned as the lockstep pair),
  ``core_steps_per_s`` (the bare in-process step: plant, sensors, estimator, controller; no
  commander, GCS or logging; in this process, as ``inprocess_steps_per_s``), their serial sum
  ``lockstep_limit_steps_per_s`` = 1 / (1 / ping-pong + 1 / core) and ``lockstep_vs_limit`` =
  lockstep steps/s / that. With ``inprocess``: ``inprocess_vs_core`` (in-process loop / core loop,
  the same scenario and length) and ``latency_p50_vs_inprocess_step`` (the fc's latency p50 in
  units of one in-process step).

    python -m bench.sitl [--repeat N] [--duration S] [--cpu auto|none|N] [--limit-only | --quick | --spin US]

``--limit-only``: just the limit (ping-pong and core, a few seconds); ``--quick``: the limit and the
plain lockstep runs with their ratios (no logging, real-time or unpinned runs); ``--spin US``: the
lockstep without and with ``--spin-us US`` on both sides, both processes on one CPU and on a CPU
each (the child processes' CPU time per step too: what the spinning costs).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

from bench import limit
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


def pick_cpu(cpu) -> int | tuple | None:
    """``"auto"`` -> the lowest CPU this process may run on; ``None`` / ``"none"`` -> None (no
    pinning); a number -> that CPU; ``"split"`` -> (sim CPU, fc CPU): the two lowest, one process
    on each (for ``--spin-us``: each process keeps a CPU of its own)."""
    if cpu is None or cpu == "none":
        return None
    allowed = os.sched_getaffinity(0)
    if cpu == "auto":
        return min(allowed)
    if cpu == "split":
        if len(allowed) < 2:
            raise ValueError("--cpu split needs two CPUs")
        a, b = sorted(allowed)[:2]
        return (a, b)
    if int(cpu) not in allowed:
        raise ValueError(f"CPU {cpu} is not one this process may use ({sorted(allowed)})")
    return int(cpu)


LOG_AB_S = 0.1  # logging-cost runs: logging on and off in alternate windows of this much wall time


def _lockstep_run(duration_s: float, log: bool, cpu: int | tuple | None = None, spin_us: int = 0,
                  probe=None) -> dict:
    """One lockstep flight; the fc's --stats-file (with ``sim_stats``: the simulator's). ``cpu``:
    one CPU for both, None (the scheduler), or (sim CPU, fc CPU); ``spin_us``: --spin-us on both."""
    with tempfile.TemporaryDirectory() as tmp:
        stats, sim_stats = Path(tmp) / "stats.json", Path(tmp) / "sim-stats.json"
        spin = ["--spin-us", str(spin_us)] if spin_us else []
        args = ["--quiet", "--stats-file", str(stats)] + (["--log-ab", str(LOG_AB_S)] if log else []) + spin
        stack = SitlStack(scenario=SCENARIO, speed=0.0, duration_s=duration_s, fc_args=args,
                          sim_args=["--quiet", "--stats-file", str(sim_stats)] + spin,
                          log_dir=str(Path(tmp) / "logs") if log else None, cpu=cpu)
        with stack:
            _take_off(stack)
            extra = probe(stack) if probe is not None else None
            stack.wait_sim(timeout_s=duration_s * 2 + 60)
        st = json.loads(stats.read_text())
        if extra is not None:
            st["probe"] = extra
        if sim_stats.exists():
            st["sim_stats"] = json.loads(sim_stats.read_text())
        return st


def _proc_cpu_s(pid: int) -> float:
    """utime + stime of a process (/proc), s."""
    with open(f"/proc/{pid}/stat") as f:
        v = f.read().rsplit(")", 1)[1].split()
    return (int(v[11]) + int(v[12])) / os.sysconf("SC_CLK_TCK")


def _cpu_probe(stack, settle_s: float = 0.5, window_s: float = 2.0) -> tuple[float, float]:
    """Both processes' CPU seconds over ``window_s`` of wall time in the middle of the flight."""
    import time

    time.sleep(settle_s)
    pids = [p.pid for p in stack.procs]
    a, t0 = sum(_proc_cpu_s(p) for p in pids), time.monotonic()
    time.sleep(window_s)
    return sum(_proc_cpu_s(p) for p in pids) - a, time.monotonic() - t0


def measure_spin(repeat: int = 3, duration_s: float = 30.0, spin_us: int = 200) -> dict:
    """``--spin``: the lockstep without and with --spin-us on both sides, both on one CPU and on
    a CPU each, interleaved; steps/s medians and each process's CPU time per step (``os`` times
    of the children, which is what a spinning process costs)."""
    cases = [("one CPU", "auto", 0), ("one CPU, spin", "auto", spin_us), ("a CPU each", "split", 0),
             ("a CPU each, spin", "split", spin_us)]
    res: dict = {name: [] for name, _, _ in cases}
    for _ in range(repeat):
        for name, cpu, sp in cases:
            st = _lockstep_run(duration_s, log=False, cpu=pick_cpu(cpu), spin_us=sp, probe=_cpu_probe)
            cpu_s, wall = st["probe"]  # CPU seconds of both processes over ``wall`` seconds of the flight
            steps = st["steps_per_s"] * wall
            res[name].append((st["steps_per_s"], cpu_s / steps * 1e6 if steps else None, st["latency_us"]["p50"],
                              st.get("spin"), st.get("sim_stats", {}).get("spin")))
    out = {"spin_us": spin_us}
    for name, rows in res.items():
        mid = sorted(rows, key=lambda r: r[0])[len(rows) // 2]
        out[name] = {"steps_per_s": round(statistics.median(r[0] for r in rows)),
                     "cpu_us_per_step_both": round(statistics.median(r[1] for r in rows), 1),
                     "latency_us_p50": mid[2], "fc_spin": mid[3], "sim_spin": mid[4]}
    return out


def _realtime_run(duration_s: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        stack = SitlStack(scenario=SCENARIO, realtime=True, duration_s=duration_s,
                          fc_args=["--quiet", "--stats-file", str(stats)], sim_args=["--quiet"])
        with stack:
            _take_off(stack)
            stack.wait_sim(timeout_s=duration_s + 30)
        return json.loads(stats.read_text())


CORE_S = 20.0  # simulated seconds of each core-loop run (as bench.__main__.inprocess_speed)
PINGPONG_S = 2.0  # wall seconds of each ping-pong run


def _core_run() -> float:
    from sim_bridge.inprocess import core_steps_per_s
    from sim_bridge.scenario import load_scenario

    return core_steps_per_s(load_scenario(SCENARIO), CORE_S)


def _limit(pp: list[float], co: list[float]) -> dict:
    p, c = statistics.median(pp), statistics.median(co)
    return {"udp_pingpong_rt_per_s": round(p), "core_steps_per_s": round(c),
            "lockstep_limit_steps_per_s": round(limit.limit_of(p, c))}


def measure_limit(repeat: int = 3, cpu="best") -> dict:
    """The limit alone (``--limit-only``): ping-pong (for each placement) and core loop, medians
    of ``repeat``."""
    pl = placements(cpu)
    pps: dict = {k: [] for k, _ in pl}
    co = []
    for _ in range(repeat):
        for k, c in pl:
            pps[k].append(limit.udp_pingpong(PINGPONG_S, c))
        co.append(_core_run())
    if len(pl) == 1:
        return _limit(pps[pl[0][0]], co)
    return {k: _limit(pps[k], co) for k, _ in pl}


def placements(cpu="best") -> list[tuple[str, int | tuple | None]]:
    """The lockstep pair's placements to measure: ``"best"`` -> both on one CPU and (with two CPUs
    or more) a CPU each, the faster of them reported; anything else -> that one (pick_cpu)."""
    if cpu != "best":
        c = pick_cpu(cpu)
        return [(_cpu_key(c), c)]
    out = [("one_cpu", pick_cpu("auto"))]
    if len(os.sched_getaffinity(0)) >= 2:
        out.append(("cpu_each", pick_cpu("split")))
    return out


def _cpu_key(c) -> str:
    return "cpu_each" if isinstance(c, tuple) else ("unpinned" if c is None else "one_cpu")


def _placed(runs: dict, pps: dict, co: list, pl: list) -> dict:
    """The placements' figures (suffixed ``_one_cpu`` / ``_cpu_each`` when more than one was
    measured) and the faster placement's as the run's ``lockstep_*`` / limit figures."""
    per = {}
    for k, c in pl:
        med = statistics.median(s["steps_per_s"] for s in runs[k])
        mid = sorted(runs[k], key=lambda s: s["steps_per_s"])[len(runs[k]) // 2]  # the median run
        per[k] = (med, mid, _limit(pps[k], co), c)
    best = max(per, key=lambda k: per[k][0])
    med, mid, lim, c = per[best]
    out = dict(lim)
    out.update({"lockstep_steps_per_s": round(med), "latency_us_p50": mid["latency_us"]["p50"],
                "latency_us_p99": mid["latency_us"]["p99"],
                "latency_incl_sendto_us_p50": mid["latency_incl_sendto_us"]["p50"],
                "lockstep_cpu": _cpu_txt(c)})
    if len(pl) > 1:
        for k, (med, mid, lim, _) in per.items():
            out[f"lockstep_steps_per_s_{k}"] = round(med)
            out[f"udp_pingpong_rt_per_s_{k}"] = lim["udp_pingpong_rt_per_s"]
            out[f"lockstep_vs_limit_{k}"] = round(med / lim["lockstep_limit_steps_per_s"], 3)
            out[f"latency_us_p50_{k}"] = mid["latency_us"]["p50"]
    return out


def measure_quick(repeat: int = 3, duration_s: float = 30.0, cpu="best") -> dict:
    """``--quick``: the limit and plain lockstep runs for each placement, interleaved; the ratios
    of the issue for the faster placement."""
    pl = placements(cpu)
    pps: dict = {k: [] for k, _ in pl}
    runs: dict = {k: [] for k, _ in pl}
    co, inp = [], []
    for _ in range(repeat):
        for k, c in pl:
            pps[k].append(limit.udp_pingpong(PINGPONG_S, c))
            runs[k].append(_lockstep_run(duration_s, log=False, cpu=c))
        co.append(_core_run())
        inp.append(_inprocess_run())
    out = _placed(runs, pps, co, pl)
    ip = statistics.median(inp)
    out["inprocess_steps_per_s"] = round(ip)
    out.update(_ratios(out, out["lockstep_steps_per_s"], ip))
    return out


def _inprocess_run() -> float:
    from sim_bridge.inprocess import run
    from sim_bridge.scenario import load_scenario

    return run(load_scenario(SCENARIO), controller="asmc", duration_s=CORE_S, record=False).steps_per_s


def _cpu_txt(core: int | tuple | None) -> str:
    if isinstance(core, tuple):
        return f"a CPU each (sim-bridge on CPU {core[0]}, fc on CPU {core[1]})"
    return "unpinned" if core is None else f"both on CPU {core}"


def _ratios(out: dict, lockstep: float, inprocess: float | None) -> dict:
    r = {"lockstep_vs_limit": round(lockstep / out["lockstep_limit_steps_per_s"], 3)}
    if inprocess:
        r["lockstep_vs_inprocess"] = round(lockstep / inprocess, 3)
        r["inprocess_vs_core"] = round(inprocess / out["core_steps_per_s"], 3)
        if out.get("latency_us_p50") is not None:
            r["latency_p50_vs_inprocess_step"] = round(out["latency_us_p50"] * inprocess * 1e-6, 3)
    return r


def measure(repeat: int = 3, inprocess: float | None = None, duration_s: float = 60.0,
            cpu="best", unpinned: bool = True) -> dict:
    pl = placements(cpu)
    log_cpu = pl[0][1]  # the logging-cost runs: the first placement (one CPU by default)
    # This VM's speed drifts by 10-25 % from one run to the next (even from one second to the
    # next), far more than the logging cost: runs without and with logging would compare the
    # drift. So the logging cost comes from within one run: the fc logs in every other window of
    # LOG_AB_S wall seconds (--log-ab) and sums steps and wall time per state. The limit's runs
    # (ping-pong for each placement, core loop) go in the same rounds, so the ratio to it sees the
    # same drift.
    pps: dict = {k: [] for k, _ in pl}
    runs: dict = {k: [] for k, _ in pl}
    logged, co = [], []
    for _ in range(repeat):
        for k, c in pl:
            pps[k].append(limit.udp_pingpong(PINGPONG_S, c))
            runs[k].append(_lockstep_run(duration_s, log=False, cpu=c))
        co.append(_core_run())
        logged.append(_lockstep_run(duration_s, log=True, cpu=log_cpu))
    out = _placed(runs, pps, co, pl)
    med = out["lockstep_steps_per_s"]
    cost = statistics.median(s["log_ab"]["overhead_pct"] for s in logged) / 100.0
    rt = _realtime_run(10.0)["realtime"]
    out.update({
        "lockstep_steps_per_s_logging": round(statistics.median(s["log_ab"]["on"]["steps_per_s"] for s in logged)),
        "logging_overhead_pct": round(100.0 * cost, 2),
        "logging_cpu": _cpu_txt(log_cpu),
        "rt_lateness_us_p50": rt["lateness_us"]["p50"],
        "rt_lateness_us_p99": rt["lateness_us"]["p99"],
        "rt_missed_pct": round(rt["missed_pct"], 3),
    })
    if unpinned and all(c is not None for _, c in pl):
        free = statistics.median(_lockstep_run(duration_s, log=False)["steps_per_s"] for _ in range(repeat))
        out["lockstep_steps_per_s_unpinned"] = round(free)
        out["lockstep_pinning_gain"] = round(med / free, 2) if free else None
    out.update(_ratios(out, med, inprocess))
    return out


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - a measurement
    ap = argparse.ArgumentParser(prog="python -m bench.sitl", description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=1, help="runs per figure (median); default 1")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per lockstep run")
    ap.add_argument("--cpu", default="best",
                    help="best (default): both processes on one CPU and on a CPU each, the faster reported; "
                         "auto: both on one CPU; split: a CPU each; none: the scheduler's; or a CPU number")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--limit-only", action="store_true", help="only the limit: ping-pong and core loop")
    mode.add_argument("--quick", action="store_true",
                      help="the limit, plain lockstep runs and in-process runs, interleaved, and their ratios")
    mode.add_argument("--spin", type=int, default=0, metavar="US",
                      help="lockstep without and with --spin-us US on both sides, on one CPU and on a CPU each")
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.duration <= 0:
        ap.error("--repeat and --duration must be positive")
    if a.cpu not in ("best", "auto", "split", "none") and not a.cpu.isdigit():
        ap.error("--cpu must be best, auto, split, none or a CPU number")
    if a.limit_only:
        res = measure_limit(repeat=a.repeat, cpu=a.cpu)
    elif a.spin:
        res = measure_spin(repeat=a.repeat, duration_s=a.duration, spin_us=a.spin)
    elif a.quick:
        res = measure_quick(repeat=a.repeat, duration_s=a.duration, cpu=a.cpu)
    else:
        res = measure(repeat=a.repeat, duration_s=a.duration, cpu=a.cpu)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
