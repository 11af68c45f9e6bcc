"""What a Dask worker's own timers cost a flight: one campaign flight on a 1-worker LocalCluster
with the campaign's worker settings (mavlink_tools.campaign.runner.WORKER_CONFIG: Dask's timers),
with the event-loop watchdog and the system monitor slowed to 1 s / 5 s, and in this process, interleaved ``--rounds`` times (medians of 3 flights per round)::

    python -m bench.dask_timers [--rounds 4]
"""
from __future__ import annotations

import argparse
import logging
import os
import statistics
import time

from bench.campaign import ROOT

SPEC = ROOT / "campaigns" / "paper_robustness.toml"


def flight(spec_path: str = str(SPEC), n: int = 3) -> float:
    """steps/s of sample 3's asmc flight (median of ``n``)."""
    from mavlink_tools.campaign.api import flight_spec_of
    from mavlink_tools.campaign.flight import fly
    from mavlink_tools.campaign.spec import load_spec

    fs = flight_spec_of(load_spec(spec_path), 3, "asmc")
    out = []
    for _ in range(n):
        t = time.perf_counter()
        r = fly(fs)
        out.append(r["steps"] / (time.perf_counter() - t))
    return statistics.median(out)


def _on_worker(cfg: dict) -> float:
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set(cfg), LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address=None,
                                            silence_logs=logging.ERROR, memory_limit=0) as cl, Client(cl) as c:
        c.submit(flight, n=1, pure=False).result()  # imports and warms the worker
        return c.submit(flight, pure=False).result()


def main(argv: list[str] | None = None) -> int:
    from mavlink_tools.campaign.runner import WORKER_CONFIG

    ap = argparse.ArgumentParser(prog="python -m bench.dask_timers", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args(argv)
    os.environ["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    slow = {**WORKER_CONFIG, "distributed.admin.tick.interval": "1s",
            "distributed.admin.system-monitor.interval": "5s"}
    res: dict[str, list[float]] = {"dask defaults": [], "timers slowed": [], "this process": []}
    for i in range(a.rounds):
        res["dask defaults"].append(_on_worker(WORKER_CONFIG))
        res["timers slowed"].append(_on_worker(slow))
        res["this process"].append(flight())
        print(f"round {i + 1}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in res.items()), flush=True)
    med = {k: statistics.median(v) for k, v in res.items()}
    print("medians, steps/s: " + ", ".join(f"{k} {v:.0f}" for k, v in med.items()))
    print(f"worker / this process: defaults {med['dask defaults'] / med['this process']:.3f}, "
          f"timers slowed {med['timers slowed'] / med['this process']:.3f}; load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
