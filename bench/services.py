"""What the flight log and a log download cost the lockstep SITL (issue 12), on the real processes.

- ``logging``: ``fc --log-ab S`` (docs/LOGS.md): within one lockstep run the fc logs in every other
  window of S s of wall time (fc_step and PX4's topics), and its stats give steps/s with and without;
  ``overhead_pct`` per run and the median.
- ``download``: lockstep runs without and with a log download in progress (a pymavlink client
  downloading an 8 MB file of ``--log-dir`` over LOG_REQUEST_DATA / LOG_DATA again and again for the
  whole run), alternating, the flight log on in both; the fc's steps/s and latency p50 / p99
  (HIL_SENSOR received -> HIL_ACTUATOR_CONTROLS sent), and the download rate.

    python -m bench.services [--repeat N] [--duration S] [--cpu auto|none|N] [--only logging|download]

Both processes of a run on one CPU as in ``make bench`` (bench/sitl.py); the download client in
this process, on the other CPUs (what the client costs is not the fc's).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

from bench.sitl import LOG_AB_S, SCENARIO, _take_off, pick_cpu
from mavlink_tools.launch import SitlStack

os.environ.setdefault("MAVLINK20", "1")


def _run(duration_s: float, cpu, *, log_ab: bool = False, download: bool = False) -> dict:
    """One lockstep run with the flight log on (``log_ab``: alternating); ``download``: with the
    client downloading meanwhile (both download figures log, so that only the download differs)."""
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        logs = Path(tmp) / "logs"
        logs.mkdir()
        (logs / "2020-01-01_00-00-00_flight1.ulg").write_bytes(os.urandom(8 << 20))
        args = ["--quiet", "--stats-file", str(stats)] + (["--log-ab", str(LOG_AB_S)] if log_ab else [])
        stack = SitlStack(scenario=SCENARIO, speed=0.0, duration_s=duration_s, fc_args=args, sim_args=["--quiet"],
                          log_dir=str(logs), cpu=cpu)
        got = {"bytes": 0, "s": 0.0}
        mine = os.sched_getaffinity(0)
        if download and cpu is not None and len(mine) > 1:
            os.sched_setaffinity(0, mine - {cpu})  # the client off the pair's CPU (it is not the fc's cost)
        try:
            return _flight(stack, duration_s, download, got, stats)
        finally:
            os.sched_setaffinity(0, mine)


def _flight(stack: SitlStack, duration_s: float, download: bool, got: dict, stats: Path) -> dict:
    with stack:
        _take_off(stack)
        stop = threading.Event()
        th = None
        if download:
            th = threading.Thread(target=_download, args=(stack.gcs_url, stop, got), daemon=True)
            th.start()
        stack.wait_sim(timeout_s=duration_s * 3 + 60)
        stop.set()
        if th is not None:
            th.join(10.0)
    st = json.loads(stats.read_text())
    st["download"] = got
    return st


def _download(url: str, stop: threading.Event, got: dict) -> None:
    """LOG_REQUEST_LIST, then the largest log again and again until ``stop``."""
    from pymavlink import mavutil

    c = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common")
    try:
        c.wait_heartbeat(timeout=10)
        c.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        entries = {}
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            m = c.recv_match(type="LOG_ENTRY", blocking=True, timeout=0.5)
            if m is not None:
                entries[m.id] = m.size
                if len(entries) >= m.num_logs:
                    break
        if not entries:
            return
        log_id = max(entries, key=entries.get)
        t0 = time.monotonic()
        while not stop.is_set():
            c.mav.log_request_data_send(1, 1, log_id, 0, 0xFFFFFFFF)
            last = time.monotonic()
            while not stop.is_set():
                m = c.recv_match(type="LOG_DATA", blocking=True, timeout=0.5)
                if m is None:
                    if time.monotonic() - last > 2.0:
                        break  # asked again
                    continue
                last = time.monotonic()
                got["bytes"] += m.count
                if m.count < 90:
                    break
        got["s"] = time.monotonic() - t0
    finally:
        c.close()


def measure(repeat: int = 3, duration_s: float = 60.0, cpu="auto", only: str = "") -> dict:
    core = pick_cpu(cpu)
    out: dict = {"cpu": "unpinned" if core is None else f"both on CPU {core}"}
    if only != "download":
        runs = [_run(duration_s, core, log_ab=True) for _ in range(repeat)]
        costs = [r["log_ab"]["overhead_pct"] for r in runs]
        out["logging"] = {
            "overhead_pct_runs": [round(c, 2) for c in costs], "overhead_pct": round(statistics.median(costs), 2),
            "steps_per_s_on": round(statistics.median(r["log_ab"]["on"]["steps_per_s"] for r in runs)),
            "steps_per_s_off": round(statistics.median(r["log_ab"]["off"]["steps_per_s"] for r in runs))}
    if only == "logging":
        return out
    plain, dl = [], []
    for _ in range(repeat):
        plain.append(_run(duration_s, core))
        dl.append(_run(duration_s, core, download=True))

    def summary(rs: list[dict]) -> dict:
        return {"steps_per_s": round(statistics.median(r["steps_per_s"] for r in rs)),
                "latency_p50_us": statistics.median(r["latency_us"]["p50"] for r in rs),
                "latency_p99_us": statistics.median(r["latency_us"]["p99"] for r in rs),
                "runs_steps_per_s": [round(r["steps_per_s"]) for r in rs],
                "runs_p99_us": [r["latency_us"]["p99"] for r in rs],
                "transfer_share_pct": [round(100 * r["gcs"]["transfer_s"] / r["wall_s"], 1) for r in rs]}

    rate = [r["download"]["bytes"] / r["download"]["s"] / 1e3 for r in dl if r["download"]["s"] > 0]
    out["download"] = {"without": summary(plain), "with": summary(dl), "rate_kB_s": [round(x) for x in rate]}
    return out


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - a measurement
    ap = argparse.ArgumentParser(prog="python -m bench.services", description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (median); default 3")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    ap.add_argument("--cpu", default="auto", help="auto (default): both processes on one CPU; none; or a CPU number")
    ap.add_argument("--only", choices=("logging", "download"), default="", help="one of the two figures")
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.duration <= 0:
        ap.error("--repeat and --duration must be positive")
    print(json.dumps(measure(repeat=a.repeat, duration_s=a.duration, cpu=a.cpu, only=a.only), indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
