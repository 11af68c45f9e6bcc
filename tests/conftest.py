"""Process fixtures for SITL tests: free ports, the REAL `sim-bridge` and `fc --sitl` processes,
and a pymavlink ground-station client.

Every process is started with ``sys.executable -m ...`` in its own session, its stdout and stderr
go to files under the test's tmp_path (never pipes: a full pipe would block the process), and it
is stopped by PID at teardown, also when the test fails: SIGTERM, wait, then SIGKILL. An fc
gets ``--param-file none`` unless the test names a parameter file or runs it in a directory of
its own (``cwd``): in the repository its default fc-params-N.toml would carry one test's
parameters into the next.
"""
from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from mavlink_tools.launch import free_port

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil: MAVLink 2 (set before importing it)

ROOT = Path(__file__).resolve().parents[1]


# -- ports: mavlink_tools.launch.free_port (the tests import it from here) ---------------------
@pytest.fixture
def free_udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


@pytest.fixture
def free_tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


# -- processes ---------------------------------------------------------------------------------
class Proc:
    """A child process with its output in files."""

    def __init__(self, name: str, args: list[str], logdir: Path, env: dict | None = None, cwd: Path | None = None):
        self.name = name
        self.args = [sys.executable, "-m", *args]
        self.out_path = logdir / f"{name}.out"
        self.err_path = logdir / f"{name}.err"
        k = 1
        while self.out_path.exists():  # two processes of the same name in one test
            k += 1
            self.out_path = logdir / f"{name}-{k}.out"
            self.err_path = logdir / f"{name}-{k}.err"
        e = dict(os.environ)
        e["PYTHONUNBUFFERED"] = "1"
        if cwd is not None:  # run elsewhere, still this checkout's code
            e["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), e.get("PYTHONPATH", "")]))
        e.update(env or {})
        self._out = open(self.out_path, "wb")  # noqa: SIM115
        self._err = open(self.err_path, "wb")  # noqa: SIM115
        self.p = subprocess.Popen(self.args, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL,
                                  cwd=cwd or ROOT, env=e, start_new_session=True)
        self.pid = self.p.pid

    @property
    def returncode(self) -> int | None:
        return self.p.poll()

    def alive(self) -> bool:
        return self.p.poll() is None

    def out(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.out_path.read_text(errors="replace")

    def err(self) -> str:
        if not self._err.closed:
            self._err.flush()
        return self.err_path.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        return self.p.wait(timeout)

    def send_signal(self, sig: int) -> None:
        if self.p.poll() is None:
            os.kill(self.pid, sig)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 5.0) -> int:
        """Signal by PID, wait, then SIGKILL. Returns the exit status."""
        if self.p.poll() is None:
            try:
                os.kill(self.pid, sig)
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, signal.SIGKILL)
                self.p.wait(5)
            except ProcessLookupError:
                pass
        for f in (self._out, self._err):
            if not f.closed:
                f.close()
        return self.p.returncode

    def describe(self) -> str:
        return (f"--- {self.name} rc={self.p.poll()} args={' '.join(self.args[2:])}\n"
                f"stdout:\n{self.out()[-3000:]}\nstderr:\n{self.err()[-3000:]}")


@pytest.fixture
def procs(tmp_path, request):
    """start(name, *module_args, env=None, cwd=None) -> Proc; every process is stopped by PID at
    teardown. ``cwd``: run there (default the repository) with this checkout on PYTHONPATH."""
    started: list[Proc] = []

    def start(name: str, *args: str, env: dict | None = None, cwd: Path | None = None) -> Proc:
        args = [str(a) for a in args]
        if args and args[0] == "fc.cli" and "--param-file" not in args and cwd is None:
            args += ["--param-file", "none"]  # nothing persists between tests (they run in the repository)
        p = Proc(name, args, tmp_path, env, cwd)
        started.append(p)
        return p

    start.started = started  # type: ignore[attr-defined]
    yield start
    failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
    for p in reversed(started):
        p.stop()
    if failed:
        for p in started:
            print(p.describe())


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


def start_sim(procs, listen: str, *args: str) -> Proc:
    return procs("sim-bridge", "sim_bridge.cli", "--listen", listen, *args)


def start_fc(procs, sim: str, gcs_port: int | None, *args: str) -> Proc:
    gcs = ["--gcs", f"udp:127.0.0.1:{gcs_port}"] if gcs_port else []
    return procs("fc", "fc.cli", "--sitl", "--sim", sim, *gcs, *args)


# -- ground-station client ---------------------------------------------------------------------
class GcsClient:
    """pymavlink ground station listening where the fc sends (udpin), sysid 255."""

    def __init__(self, port: int):
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.mav = self.conn.mav
        self.last: dict[str, object] = {}
        self.named: dict[str, tuple[int, float]] = {}  # NAMED_VALUE_FLOAT name -> (time_boot_ms, value)
        self.named_history: dict[str, list[tuple[int, float]]] = {}
        self.statustext: list[str] = []

    def close(self) -> None:
        self.conn.close()

    def _note(self, m) -> None:
        t = m.get_type()
        self.last[t] = m
        if t == "NAMED_VALUE_FLOAT":
            name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name
            self.named[name] = (m.time_boot_ms, m.value)
            self.named_history.setdefault(name, []).append((m.time_boot_ms, m.value))
        elif t == "STATUSTEXT":
            self.statustext.append(m.text)

    def recv(self, timeout: float = 0.1):
        """Next message; ``timeout`` <= 0 polls without waiting."""
        if timeout <= 0:  # mavutil's recv_match(timeout=0) returns before reading anything
            m = self.conn.recv_match(blocking=False)
        else:
            m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_type() != "BAD_DATA":
            self._note(m)
            return m
        return None

    def recv_match(self, type=None, timeout: float = 5.0, condition=None):  # noqa: A002
        """Next message of ``type`` (a name or list of names) satisfying ``condition(m)``."""
        types = {type} if isinstance(type, str) else (set(type) if type else None)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(min(0.1, max(0.0, end - time.monotonic())))
            if m is None:
                continue
            if types and m.get_type() not in types:
                continue
            if condition is not None and not condition(m):
                continue
            return m
        return None

    def wait_heartbeat(self, timeout: float = 15.0):
        m = self.recv_match("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1)
        if m is not None:
            self.conn.target_system = m.get_srcSystem()
            self.conn.target_component = m.get_srcComponent()
        return m

    def command_long(self, command: int, *params: float, timeout: float = 2.0, retries: int = 3):
        """COMMAND_LONG to the vehicle whose HEARTBEAT was seen (else (1, 1)); returns its
        COMMAND_ACK (retried like MAVSDK) or None."""
        p = list(params) + [0.0] * (7 - len(params))
        sysid = self.conn.target_system or 1
        for attempt in range(retries):
            self.mav.command_long_send(sysid, 1, command, attempt, *p)
            ack = self.recv_match("COMMAND_ACK", timeout / retries, lambda m: m.command == command)
            if ack is not None:
                return ack
        return None

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.recv(0.05)


@pytest.fixture
def gcs_client():
    """gcs_client(port) -> GcsClient; closed at teardown."""
    made: list[GcsClient] = []

    def make(port: int) -> GcsClient:
        c = GcsClient(port)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


# -- a whole SITL stack ------------------------------------------------------------------------
@dataclass
class Sitl:
    sim: Proc
    fc: Proc
    gcs: GcsClient
    hil: str
    gcs_port: int
    truth_csv: Path
    stats: Path
    extra: dict = field(default_factory=dict)

    def truth(self) -> dict[str, list[float]]:
        """The simulator's ground-truth CSV as columns."""
        lines = self.truth_csv.read_text().splitlines()
        head = lines[0].split(",")
        cols: dict[str, list[float]] = {h: [] for h in head}
        for ln in lines[1:]:
            if not ln:
                continue
            for h, v in zip(head, ln.split(",")):
                cols[h].append(float(v))
        return cols

    def describe(self) -> str:
        return self.sim.describe() + "\n" + self.fc.describe()


@pytest.fixture
def sitl(procs, gcs_client, tmp_path):
    """sitl(transport='udp', scenario=None, airframe=None, duration=20, speed=0, sim_args=(), fc_args=())
    -> Sitl with both processes started and a GCS client that has seen the fc's HEARTBEAT."""

    def start(transport: str = "udp", scenario: str | Path | None = None, airframe: str | Path | None = None,
              duration: float = 20.0, speed: float = 0.0, sim_args=(), fc_args=()) -> Sitl:
        kind = socket.SOCK_STREAM if transport == "tcp" else socket.SOCK_DGRAM
        hil_port = free_port(kind)
        gcs_port = free_port()
        hil_ep = f"{transport}:127.0.0.1:{hil_port}"
        csv = tmp_path / f"truth-{hil_port}.csv"
        stats = tmp_path / f"fc-stats-{hil_port}.json"
        sargs = ["--speed", str(speed), "--duration", str(duration), "--log", str(csv), *sim_args]
        if scenario:
            sargs += ["--scenario", str(scenario)]
        client = gcs_client(gcs_port)  # listening before the fc starts sending
        sim = start_sim(procs, hil_ep, *sargs)
        fargs = ["--stats-file", str(stats), *fc_args]
        if airframe:
            fargs += ["--airframe", str(airframe)]
        fc = start_fc(procs, hil_ep, gcs_port, *fargs)
        s = Sitl(sim, fc, client, hil_ep, gcs_port, csv, stats)
        hb = client.wait_heartbeat(20.0)
        assert hb is not None, "no HEARTBEAT from the fc\n" + s.describe()
        return s

    return start


def mean(xs) -> float:
    xs = list(xs)
    return sum(xs) / len(xs) if xs else math.nan
