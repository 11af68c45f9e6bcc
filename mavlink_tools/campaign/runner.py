"""Running a campaign's flights on Dask: an embedded LocalCluster by default, any cluster by address.

- Embedded: ``distributed.LocalCluster`` with N worker *processes* of one thread each (the flights
  are pure Python: threads would only share one GIL), on 127.0.0.1, no dashboard.
- ``--scheduler tcp://HOST:PORT``: a ``distributed.Client`` to that scheduler, nothing else changes.
  Its workers must be able to import this project (run them from the repository or with it installed).
- Tasks are batches of flights (:func:`batch_size`) so that the per-task cost of scheduling,
  transfer and writing a part stays under 2 % of the flying time; every task's result is written
  to disk as it arrives (results.PartStore), and its future released. A worker that dies takes
  only its running task with it: the scheduler runs that task again elsewhere (Dask's own
  rescheduling of lost tasks); a task that keeps killing workers is given up after Dask's
  ``allowed-failures`` and its flights are reported as missing (a rerun resumes them).
- Every flight is a pure function of its FlightSpec: the rows are the same on 1, 2 or 20 workers.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

TASK_OVERHEAD_S = 0.01  # per task: scheduling, result transfer, writing its part (measured: a few ms)
MAX_OVERHEAD = 0.02  # the share of flying time that may go to that
EST_STEPS_PER_S = 12_000.0  # a conservative single-core step rate, to size batches before any flight
MAX_PARTS = 400  # at most this many part files
TASK_MAX_S = 30.0  # at most this much work per task (what an interrupted run can lose)
LAND_EST_S = 5.0  # simulated s a landing adds, for the estimate


def batch_size(n: int, steps_per_flight: float, workers: int, forced: int = 0) -> int:
    """Flights per task: enough that TASK_OVERHEAD_S is under MAX_OVERHEAD of a task's flying time
    (and at most MAX_PARTS parts), few enough that every worker gets several tasks (load balance at
    the end) and a task stays under TASK_MAX_S."""
    if forced > 0:
        return forced
    est_s = max(1e-3, steps_per_flight / EST_STEPS_PER_S)
    b = max(1, math.ceil(TASK_OVERHEAD_S / (MAX_OVERHEAD * est_s)), math.ceil(n / MAX_PARTS))
    b_balance = max(1, n // (4 * max(1, workers)))
    b_time = max(1, int(TASK_MAX_S / est_s))
    return max(1, min(b, b_balance, b_time))


@dataclass
class RunInfo:
    total: int = 0  # flights x controllers in the plan
    done_before: int = 0  # found on disk (resumed)
    ran: int = 0  # flown in this run
    failures: int = 0  # unsuccessful flights flown in this run
    errors: int = 0  # flights that raised (counted in failures too)
    lost: int = 0  # flights of tasks Dask gave up on
    workers: int = 0
    scheduler: str = "embedded"
    batch: int = 0
    tasks: int = 0
    wall_s: float = 0.0  # submitting the first task to the last result
    setup_s: float = 0.0  # cluster start and worker warm-up
    compute_s: float = 0.0  # sum of the tasks' own time on the workers
    steps: int = 0
    sim_s: float = 0.0
    lost_errors: list = field(default_factory=list)
    first_error: str = ""

    @property
    def overhead(self) -> float | None:
        """1 - compute / (wall x workers): the share of the workers' time not spent flying."""
        if self.wall_s <= 0 or self.workers <= 0:
            return None
        return 1.0 - self.compute_s / (self.wall_s * self.workers)


class Progress:
    """flights done / total, failures, rate and ETA on one terminal line (stderr), only on a TTY."""

    def __init__(self, total: int, done0: int, enabled: bool | None = None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total, self.done0 = total, done0
        self.t0 = time.monotonic()
        self._last = 0.0

    def update(self, done: int, failures: int, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < 0.2:
            return
        self._last = now
        ran = done - self.done0
        el = now - self.t0
        rate = ran / el if el > 0 and ran > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.nan
        w = 28
        k = int(w * done / self.total) if self.total else w
        bar = "#" * k + "." * (w - k)
        eta_s = "--" if not math.isfinite(eta) else _dur(eta)
        self.stream.write(f"\r[{bar}] {done}/{self.total} flights, {failures} failed, "
                          f"{rate:.1f}/s, ETA {eta_s}   ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _dur(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s // 60 % 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


# the embedded cluster's worker settings (an external cluster keeps its own: docs/CAMPAIGNS.md)
# (the workers' other timers, the 20 ms event-loop watchdog and the 0.5 s system monitor, were
# measured to cost a flight nothing beyond the noise: python -m bench.dask_timers)
WORKER_CONFIG = {"distributed.worker.profile.enabled": False}


def _warm() -> int:
    """Run on every worker first: a 0.1 s flight imports and primes the whole flight code (a worker
    that cannot import this project is reported at once, before any flight is submitted)."""
    import tomllib

    from mavlink_tools.campaign.flight import FlightSpec, fly
    from mavlink_tools.campaign.spec import repo_root

    data = tomllib.loads((repo_root() / "scenarios" / "paper_tracking.toml").read_text())
    fly(FlightSpec(flight=-1, controller="asmc", seed=1, scenario=data, duration_s=0.1, land=False))
    return os.getpid()


class Cluster:
    """A Dask client on an embedded LocalCluster or on ``scheduler``; a context manager."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        self.scheduler = scheduler
        self.n_workers = workers or os.cpu_count() or 1
        self.client = None
        self.cluster = None
        self.setup_s = 0.0

    def __enter__(self) -> Cluster:
        t0 = time.monotonic()
        from distributed import Client

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="20s", set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from None
        else:
            import dask
            from distributed import LocalCluster

            # the workers must import this checkout (not another install): they inherit sys.path[0]
            root = str(Path(__file__).resolve().parents[2])
            pp = os.environ.get("PYTHONPATH", "")
            if root not in pp.split(os.pathsep):
                os.environ["PYTHONPATH"] = root + (os.pathsep + pp if pp else "")
            # no statistical profiler in the workers: sampling the task's Python stack every 10 ms
            # costs pure-Python flights several per cent (the nannies pass this config on)
            with dask.config.set(WORKER_CONFIG):
                self.cluster = LocalCluster(n_workers=self.n_workers, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                            silence_logs=logging.ERROR, memory_limit=0)
            self.client = Client(self.cluster, set_as_default=False)
        try:
            self.client.wait_for_workers(1, timeout=60)
            self.client.run(_warm)
        except Exception as exc:
            self.__exit__(None, None, None)
            raise ConnectionError(f"the Dask workers cannot run the flights (is this project importable "
                                  f"there?): {type(exc).__name__}: {exc}") from None
        self.setup_s = time.monotonic() - t0
        return self

    @property
    def workers(self) -> int:
        info = self.client.scheduler_info(n_workers=-1) if self.client is not None else {}
        return sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()) or 1

    def __exit__(self, *exc) -> None:
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing after an error or interrupt
                    pass
        self.client = self.cluster = None


def run_flights(cluster: Cluster, flights: list, batch: int, on_batch, progress: Progress | None = None,
                info: RunInfo | None = None) -> RunInfo:
    """Fly ``flights`` (FlightSpecs) in batches on the cluster; ``on_batch(rows)`` is called in the
    driver as each batch finishes (in completion order). Returns the run's figures."""
    from distributed import as_completed

    from mavlink_tools.campaign.flight import fly_batch

    info = info or RunInfo()
    client = cluster.client
    batches = [flights[i:i + batch] for i in range(0, len(flights), batch)]
    info.batch, info.tasks = batch, len(batches)
    done = info.done_before
    t0 = time.monotonic()
    futures = client.map(fly_batch, batches, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    try:
        for fut in as_completed(futures, loop=client.loop):
            i = index[fut.key]
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after allowed-failures
                info.lost += len(batches[i])
                info.lost_errors.append(f"{type(exc).__name__}: {exc}")
                fut.release()
                continue
            fut.release()
            rows = res["rows"]
            for r in rows:
                r["worker"] = res["pid"]
            on_batch(rows)
            info.compute_s += res["compute_s"]
            info.ran += len(rows)
            for r in rows:
                if not r.get("success"):
                    info.failures += 1
                if str(r.get("failure", "")).startswith("error"):
                    info.errors += 1
                    if not info.first_error:
                        info.first_error = r.get("error") or r.get("failure", "")
                info.steps += int(r.get("steps") or 0)
                info.sim_s += float(r.get("sim_s") or 0.0)
            done += len(rows)
            if progress is not None:
                progress.update(done, info.failures)
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        info.wall_s = time.monotonic() - t0
        if progress is not None:
            progress.update(done, info.failures, force=True)
    return info
