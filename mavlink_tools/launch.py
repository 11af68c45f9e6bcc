"""Start and stop a SITL stack (`sim-bridge` + `fc --sitl`) on free local ports.

Used by `make demo`, the benchmark and scripts. Every process started is stopped by PID
(SIGTERM, then SIGKILL after a grace period) when the context exits, also on exceptions and Ctrl-C.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port that is free on 127.0.0.1 for both UDP and TCP right now (``kind``: the socket type
    it is bound with first, SOCK_DGRAM or SOCK_STREAM)."""
    for _ in range(100):
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        other = socket.SOCK_STREAM if kind == socket.SOCK_DGRAM else socket.SOCK_DGRAM
        try:
            with socket.socket(socket.AF_INET, other) as s2:
                s2.bind(("127.0.0.1", port))
        except OSError:
            continue
        return port
    raise RuntimeError("no free port on 127.0.0.1")


@dataclass
class SitlStack:
    """A running sim-bridge + fc pair. Use as a context manager."""

    scenario: str | None = None
    speed: float = 0.0  # 0: lockstep as fast as possible; N: paced N x real time
    realtime: bool = False
    transport: str = "udp"
    airframe: str | None = None
    duration_s: float | None = None
    truth_csv: str | None = None
    log_dir: str | None = None
    fc_args: list = field(default_factory=list)
    param_file: str | None = "none"  # fc --param-file: "none" (default) so runs never share stored parameters
    sim_args: list = field(default_factory=list)
    quiet: bool = True
    cpu: int | tuple[int, int] | None = None  # pin both processes to this CPU, or (sim CPU, fc CPU):
    #                         one each (docs/SITL.md, "Performance": which is faster depends on the load)
    hil_port: int = 0
    gcs_port: int = 0
    procs: list = field(default_factory=list)
    _logs: list = field(default_factory=list)

    @property
    def gcs_url(self) -> str:
        """pymavlink URL for a ground station listening where the fc sends."""
        return f"udpin:127.0.0.1:{self.gcs_port}"

    def __enter__(self) -> SitlStack:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _spawn(self, args: list[str], name: str, cpu: int | None = None) -> subprocess.Popen:
        if self.quiet:
            log = tempfile.NamedTemporaryFile(prefix=f"{name}-", suffix=".log", delete=False)
            self._logs.append(log)
            out = err = log
        else:
            out = err = None
        pin = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
        p = subprocess.Popen([sys.executable, "-m", *args], stdout=out, stderr=err, start_new_session=True,
                             preexec_fn=pin)
        p.name = name  # type: ignore[attr-defined]
        p.logfile = log.name if self.quiet else None  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def output(self, name: str) -> str:
        """What a process printed so far (quiet mode), for error messages."""
        for p in self.procs:
            if p.name == name and p.logfile:
                return Path(p.logfile).read_text(errors="replace")
        return ""

    def start(self) -> None:
        self.hil_port = self.hil_port or free_port(socket.SOCK_STREAM if self.transport == "tcp" else socket.SOCK_DGRAM)
        self.gcs_port = self.gcs_port or free_port()
        ep = f"{self.transport}:127.0.0.1:{self.hil_port}"
        sim = ["sim_bridge.cli", "--listen", ep]
        if self.scenario:
            sim += ["--scenario", str(self.scenario)]
        if self.realtime:
            sim += ["--realtime"]
        else:
            sim += ["--speed", str(self.speed)]
        if self.duration_s is not None:
            sim += ["--duration", str(self.duration_s)]
        if self.truth_csv:
            sim += ["--log", str(self.truth_csv)]
        sim += list(self.sim_args)
        sim_cpu, fc_cpu = self.cpu if isinstance(self.cpu, tuple) else (self.cpu, self.cpu)
        self._spawn(sim, "sim-bridge", sim_cpu)
        time.sleep(0.3)  # let it bind before the fc's first heartbeat
        fc = ["fc.cli", "--sitl", "--sim", ep, "--gcs", f"udp:127.0.0.1:{self.gcs_port}"]
        if self.realtime:
            fc += ["--realtime"]
        if self.airframe:
            fc += ["--airframe", str(self.airframe)]
        if self.log_dir:
            fc += ["--log-dir", str(self.log_dir)]
        fc += list(self.fc_args)
        if self.param_file is not None and "--param-file" not in fc:
            fc += ["--param-file", str(self.param_file)]
        self._spawn(fc, "fc", fc_cpu)
        time.sleep(0.2)
        for p in self.procs:
            if p.poll() is not None:
                err = self.output(p.name).strip().splitlines()[-1:] or [""]
                err = err[0]
                self.stop()
                raise RuntimeError(f"{p.name} exited at start ({p.returncode}): {err}")

    def wait_sim(self, timeout_s: float) -> int | None:
        """Wait for the simulator to end its run; returns its exit code (None on timeout)."""
        sim = self.procs[0]
        try:
            return sim.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, grace_s: float = 3.0) -> None:
        """SIGTERM every process started (by PID, its whole session), SIGKILL after ``grace_s``.
        A Ctrl-C meanwhile is held until every process is gone (then raised)."""
        held = []
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, lambda *_: held.append(1)) if main else None
        try:
            self._stop(grace_s)
        finally:
            if main:
                signal.signal(signal.SIGINT, old)
        if held:
            raise KeyboardInterrupt

    def _stop(self, grace_s: float) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for p in self.procs:
            try:
                p.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(2.0)
        for f in self._logs:
            f.close()
            try:
                os.unlink(f.name)
            except OSError:
                pass
        self._logs.clear()


def spare_cpu() -> int | None:
    """The highest CPU this process may use, if it has more than one (for ``SitlStack(cpu=...)``:
    the pair shares it, the caller keeps the others)."""
    allowed = os.sched_getaffinity(0)
    return max(allowed) if len(allowed) > 1 else None


def repo_root() -> Path:
    """The source checkout (scenarios/, missions/, airframes/ live there)."""
    return Path(__file__).resolve().parent.parent
