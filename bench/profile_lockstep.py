"""Where each microsecond of a lockstep step goes, in both processes (issue 16).

    python -m bench.profile_lockstep [--duration S] [--repeat N] [--cpu auto|none|N] [--json FILE]
                                     [--bare] [--null] [--icount] [--base REV]

Runs the lockstep flight of ``bench.sitl`` (mass_change, ``sim-bridge --speed 0`` + ``fc --sitl``
over UDP, both on one CPU, take-off by a pymavlink client that then lets go) with each process
started through this module (``--role fc|sim``), which wraps the parts of its step in timers
(``time.perf_counter_ns``; exclusive times: a part's own time without the parts inside it) and
writes them at exit. Nothing of the product is changed: the wrappers are installed from outside,
on the classes and module globals the loops call.

The two processes share one CPU and run strictly in turn, so the fc's ``sendto`` of the reply
holds the simulator's whole turn (the kernel runs the woken simulator at once) and the
simulator's blocking ``recvfrom`` holds the fc's: those two are reported as the *other* side's
turn, and the rest of each side adds up, with the kernel's context switches, to the wall time of
a step. Also reported: each process's CPU time per step (``/proc``: user + system), which needs
no instrumentation, and the cost of one timer wrapper (measured at exit and taken off the callers'
own time: a timed call's overhead falls mostly on its caller).

``--null`` (an experiment): from t = 3 s (after the take-off command) the fc's
``FlightStack.control_step`` (and with it the commander step) answers with the last motor command
and the simulator's ``World.step`` with the same sample, so what remains is the two loops, the
codec, the GCS link and the kernel. ``--bare``: no timers at all, only each process's CPU time per step inside its loop (user and
kernel, from ``os.times``) and the steps/s. ``--base REV``: the same profile of commit REV (a
temporary git worktree with this file copied in; parts it does not have are not timed) and of
the working tree, run alternately ``--repeat`` times each, medians side by side. ``--icount``:
instructions per step of each process instead (valgrind's callgrind; the vehicle on the ground),
the one measure here that this shared VM's load does not move.
"""
from __future__ import annotations

import argparse
import atexit
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

_pc = time.perf_counter_ns


class Timers:
    """Exclusive and inclusive time per named part (ns), and calls."""

    def __init__(self) -> None:
        self.acc: dict[str, list[int]] = {}  # name -> [inclusive ns, exclusive ns, calls, timed calls inside]
        self.stack = [[0, 0]]  # [child time, child calls] of the open frames

    def wrap(self, name: str, f):
        rec = self.acc.setdefault(name, [0, 0, 0, 0])
        stack = self.stack
        pc = _pc

        def timed(*a, **k):
            stack.append([0, 0])
            t0 = pc()
            try:
                return f(*a, **k)
            finally:
                dt = pc() - t0
                child, n = stack.pop()
                rec[0] += dt
                rec[1] += dt - child
                rec[2] += 1
                rec[3] += n
                top = stack[-1]
                top[0] += dt
                top[1] += 1

        timed.__wrapped__ = f
        return timed

    def patch(self, obj, attr: str, name: str | None = None) -> None:
        """Time ``obj.attr`` (skipped when an older tree, ``--base``, has no such attribute)."""
        f = getattr(obj, attr, None)
        if f is not None:
            setattr(obj, attr, self.wrap(name or attr, f))

    def overhead_ns(self, n: int = 200_000) -> float:
        """The cost of one wrapped call (the wrapper around an empty function), ns."""
        t = Timers()
        f = t.wrap("x", lambda: None)
        g = lambda: None  # noqa: E731
        t0 = _pc()
        for _ in range(n):
            f()
        t1 = _pc()
        for _ in range(n):
            g()
        t2 = _pc()
        return ((t1 - t0) - (t2 - t1)) / n


def _proc_cpu_s() -> float:
    """This process's CPU time (user + system), s."""
    t = os.times()
    return t.user + t.system


class _Sock:
    """A socket whose ``recvfrom`` and ``sendto`` are timed (the loops call them on ``link.sock``)."""

    def __init__(self, real, timers: Timers, recv_name: str, send_name: str) -> None:
        self._real = real
        self.recvfrom = timers.wrap(recv_name, real.recvfrom)
        self.sendto = timers.wrap(send_name, real.sendto)

    def __getattr__(self, name):
        return getattr(self._real, name)


def _wrap_sock(t: Timers, cls, recv_name: str, send_name: str) -> None:
    orig = cls.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        self.sock = _Sock(self.sock, t, recv_name, send_name)

    cls.__init__ = init


class _Poller:
    """A poll object whose ``poll`` is timed (the daemon keeps the object, the loop its method)."""

    def __init__(self, real, timers: Timers) -> None:
        self.poll = timers.wrap("poll (wait)", real.poll)
        self.register = real.register


def _install_fc(t: Timers) -> None:
    import select

    import fc.daemon as d
    from fc.commander import Commander
    from fc.core import FlightCore
    from fc.links.gcs.server import GcsServer
    from fc.links.hil import fastpath, transports
    from fc.stack import FlightStack

    D = d.Daemon
    for attr, name in (("_on_hil", "daemon._on_hil"), ("_on_sensor", "daemon._on_sensor"),
                       ("_step", "daemon._step (bookkeeping, latency rings)"),
                       ("_housekeeping", "daemon._housekeeping"), ("_services_idle", "daemon._services_idle"),
                       ("_ready", "daemon._ready (gcs sockets)")):
        t.patch(D, attr, name)
    t.patch(d, "_msg_to_sensor", "decode: msg_to_sensor")
    t.patch(d, "_sensor_payload", "decode: sensor_payload")
    t.patch(D, "_dispatch", "daemon._dispatch (general path)")
    _wrap_sock(t, transports.FcUdpLink, "recvfrom", "sendto reply (holds the simulator's turn)")
    t.patch(FlightStack, "control_step", "stack.control_step (battery check, glue)")
    t.patch(FlightStack, "commander_step", "stack.commander_step (after the reply; glue)")
    t.patch(FlightStack, "_battery", "stack._battery (50 Hz)")
    t.patch(FlightCore, "estimate", "core.estimate")
    t.patch(FlightCore, "control", "core.control")
    t.patch(Commander, "update", "commander.update")
    t.patch(fastpath.Codec, "encode_controls", "encode: HIL_ACTUATOR_CONTROLS")
    t.patch(transports.FcUdpLink, "send_bytes", "link.send_bytes")
    t.patch(transports._UdpMixin, "recv1", "recv1 (recvfrom + address check)")
    t.patch(transports._UdpMixin, "take", "link.take (general path)")
    t.patch(GcsServer, "tick", "gcs.tick")
    t.patch(GcsServer, "poll", "gcs.poll")
    t.patch(GcsServer, "flush", "gcs.flush (pending texts, changes)")
    t.patch(GcsServer, "send", "gcs.send (pymavlink pack)")
    t.patch(GcsServer, "send_frame", "gcs.send_frame (sendto)")
    t.patch(GcsServer, "_slow_timers", "gcs._slow_timers")
    from fc.links.gcs.streams import Streams

    for name in ("heartbeat", "sys_status", "gps_raw_int", "attitude", "local_position", "global_position",
                 "mission_current", "vfr_hud", "altitude", "extended_sys_state", "mass_est", "home_position",
                 "battery_status"):
        t.patch(Streams, name, f"gcs stream builder: {name}")
    orig_codec_init = fastpath.Codec.__init__

    def codec_init(self, *a, **k):
        orig_codec_init(self, *a, **k)
        if self._fast is not None:
            self._fast = t.wrap("decode: fast path", self._fast)

    fastpath.Codec.__init__ = codec_init
    real_poll = select.poll
    d.select.poll = lambda: _Poller(real_poll(), t)  # (fc.daemon builds its poll object through select.poll)


def _install_sim(t: Timers) -> None:
    from fc.links import hil
    from fc.links.hil import fastpath, transports
    from sim_bridge import bridge as b
    from sim_bridge.dynamics import Plant
    from sim_bridge.sensors import SensorSuite
    from sim_bridge.world import World

    t.patch(b.Bridge, "_emit", "bridge._emit (glue)")
    t.patch(b.Bridge, "_wait_reply", "bridge._wait_reply (glue)")
    t.patch(World, "step", "world.step (glue, events)")
    t.patch(World, "gps_due", "world.gps_due")
    t.patch(Plant, "step", "plant.step (dynamics)")
    t.patch(SensorSuite, "sample", "sensors.sample")
    t.patch(hil, "msg_to_cmd", "decode: msg_to_cmd")
    t.patch(fastpath.Codec, "encode_sensor", "encode: HIL_SENSOR")
    t.patch(fastpath.Codec, "encode_gps", "encode: HIL_GPS (10 Hz)")
    t.patch(fastpath.Codec, "encode_truth", "encode: HIL_STATE_QUATERNION (50 Hz)")
    t.patch(transports.SimUdpServer, "send_bytes", "link.send_bytes")
    t.patch(transports._UdpMixin, "recv1", "recv1")
    t.patch(transports._UdpMixin, "take", "link.take (general path)")
    t.patch(b, "_actuator_payload", "decode: actuator_payload")
    t.patch(b, "_payload_to_cmd", "decode: payload_to_cmd")
    t.patch(b.Bridge, "_send_truth", "bridge._send_truth (50 Hz)")
    _wrap_sock(t, transports.SimUdpServer, "recvfrom reply (holds the fc's turn)", "sendto")
    orig_codec_init = fastpath.Codec.__init__

    def codec_init(self, *a, **k):
        orig_codec_init(self, *a, **k)
        if self._fast is not None:
            self._fast = t.wrap("decode: fast path", self._fast)

    fastpath.Codec.__init__ = codec_init


def _install_null(role: str) -> None:
    """The steps replaced by constant answers: what the loops and the link cost alone."""
    if role == "fc":
        from fc.stack import FlightStack

        real, real_c = FlightStack.control_step, FlightStack.commander_step

        def control_step(self, sample):
            if not self.commander.armed or sample.time_us < 3_000_000:
                return real(self, sample)
            self._t = -1  # (no commander step either)
            cmd = self.core.cmd
            cmd.time_us = sample.time_us
            return cmd

        FlightStack.control_step = control_step
        FlightStack.commander_step = real_c
    else:
        from sim_bridge.world import World

        real_w = World.step

        def wstep(self, u, gripper=0.0):
            if self.time_us < 3_000_000:
                return real_w(self, u, gripper)
            self.steps += 1
            self.time_us = round(self.steps * 1e6 / self.rate_hz)
            self._sample.time_us = self.time_us
            return self._sample

        World.step = wstep


def _role_main(role: str, out: str, argv: list[str], bare: bool = False, null: bool = False) -> int:
    t = Timers()
    cpu0 = _proc_cpu_s()
    wall0 = _pc()
    loop_cpu = [0.0, 0.0]  # CPU time (user, system) of this process inside the lockstep loop, s

    def cpu_timed(f):
        def loop(*a, **k):
            c0 = os.times()
            try:
                return f(*a, **k)
            finally:
                c1 = os.times()
                loop_cpu[0] += c1.user - c0.user
                loop_cpu[1] += c1.system - c0.system
        return loop

    if null:  # experiment: the link alone (no estimator, commander, controller, plant after take-off)
        _install_null(role)
    if role == "fc":
        if not bare:
            _install_fc(t)
        import fc.daemon as d
        from fc.cli import main

        d.Daemon._loop_lockstep = cpu_timed(d.Daemon._loop_lockstep)
        t.patch(d.Daemon, "_loop_lockstep", "loop (total)")
    else:
        if not bare:
            _install_sim(t)
        from sim_bridge import bridge as b
        from sim_bridge.cli import main

        b.Bridge._run_lockstep = cpu_timed(b.Bridge._run_lockstep)
        t.patch(b.Bridge, "_run_lockstep", "loop (total)")

    import gc

    gc_ns = [0, 0, 0]  # time in the cyclic garbage collector, collections, start of the current one

    def on_gc(phase, info):
        if phase == "start":
            gc_ns[2] = _pc()
        else:
            gc_ns[0] += _pc() - gc_ns[2]
            gc_ns[1] += 1

    gc.callbacks.append(on_gc)

    def dump() -> None:
        Path(out).write_text(json.dumps({"role": role, "parts": t.acc, "cpu_s": _proc_cpu_s() - cpu0,
                                         "loop_cpu_s": loop_cpu[0] + loop_cpu[1], "loop_sys_s": loop_cpu[1],
                                         "wall_ns": _pc() - wall0, "gc_ns": gc_ns[0], "gc_n": gc_ns[1],
                                         "gc_stats": gc.get_stats(),
                                         "wrapper_ns": statistics.median(t.overhead_ns(50_000) for _ in range(5))}))

    atexit.register(dump)
    return main(argv)


# -- the driver ------------------------------------------------------------------------------------
def _run(duration_s: float, cpu: int | None, tmp: Path, bare: bool = False, null: bool = False) -> dict:
    from bench.sitl import SCENARIO, _take_off
    from mavlink_tools.launch import SitlStack

    class Profiled(SitlStack):
        def _spawn(self, args, name, *cpu):  # (cpu: SitlStack's per-process CPU, where it has one)
            role = "fc" if args[0] == "fc.cli" else "sim"
            return super()._spawn(["bench.profile_lockstep", "--role", role, "--out", str(tmp / f"{role}.json"),
                                   *(["--bare"] if bare else []), *(["--null"] if null else []), "--", *args[1:]],
                                  name, *cpu)

    stats = tmp / "stats.json"
    stack = Profiled(scenario=SCENARIO, speed=0.0, duration_s=duration_s,
                     fc_args=["--quiet", "--stats-file", str(stats)], sim_args=["--quiet"], cpu=cpu)
    with stack:
        _take_off(stack)
        stack.wait_sim(timeout_s=duration_s * 4 + 60)
        deadline = time.monotonic() + 10
        while not (tmp / "sim.json").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    st = json.loads(stats.read_text())
    return {"stats": st, "fc": json.loads((tmp / "fc.json").read_text()),
            "sim": json.loads((tmp / "sim.json").read_text())}


def breakdown(run: dict) -> dict:
    """Per step, us: each part's exclusive time, per side; the two waits; totals."""
    steps = run["stats"]["steps"]
    out: dict = {"steps": steps, "steps_per_s": round(run["stats"]["steps_per_s"]),
                 "latency_us_p50": run["stats"]["latency_us"]["p50"]}
    for side in ("fc", "sim"):
        parts = run[side]["parts"]
        loop = parts.get("loop (total)", [0, 0, 0])
        w = run[side]["wrapper_ns"]  # a timed call's cost falls mostly on its caller: taken off the caller
        per = {k: (v[1] - v[3] * w) / steps / 1000.0 for k, v in parts.items() if v[2] and k != "loop (total)"}
        per["loop itself (unwrapped code)"] = (loop[1] - loop[3] * w) / steps / 1000.0
        timed_calls = sum(v[2] for v in parts.values()) / steps
        out[side] = {"parts_us": dict(sorted(per.items(), key=lambda kv: -kv[1])),
                     "calls_per_step": {k: round(v[2] / steps, 3) for k, v in parts.items() if v[2]},
                     "cpu_us_per_step": run[side]["loop_cpu_s"] / steps * 1e6,  # in the loop (/proc)
                     "sys_us_per_step": run[side]["loop_sys_s"] / steps * 1e6,  # of which in the kernel
                     "loop_us_per_step": loop[0] / steps / 1000.0, "wrapper_ns": w,
                     "timed_calls_per_step": timed_calls,
                     "gc_us_per_step": run[side].get("gc_ns", 0) / steps / 1000.0, "gc_collections": run[side].get("gc_n", 0),
                     "gc_stats": run[side].get("gc_stats")}
    return out


def _fmt(b: dict) -> list[str]:
    lines = [f"lockstep {b['steps_per_s']} steps/s ({1e6 / b['steps_per_s']:.1f} us per step), "
             f"fc latency p50 {b['latency_us_p50']} us"]
    for side, wait in (("fc", "sendto reply (holds the simulator's turn)"),
                       ("sim", "recvfrom reply (holds the fc's turn)")):
        s = b[side]
        if not s["timed_calls_per_step"] or s["timed_calls_per_step"] <= 1.0:  # --bare
            lines.append(f"{side}: CPU time {s['cpu_us_per_step']:.1f} us per step in the loop "
                         f"({s['sys_us_per_step']:.1f} of it in the kernel); the garbage collector "
                         f"{s['gc_us_per_step']:.2f} us per step")
            continue
        own = sum(v for k, v in s["parts_us"].items() if k != wait and k != "poll (wait)")
        lines.append(f"\n{side}: own work {own:.1f} us per step (the wait on the other side: "
                     f"{s['parts_us'].get(wait, 0.0):.1f} us); CPU time {s['cpu_us_per_step']:.1f} us per step "
                     f"in the loop ({s['sys_us_per_step']:.1f} of it in the kernel); {s['timed_calls_per_step']:.1f} timed calls per step at "
                     f"{s['wrapper_ns']:.0f} ns each, taken off their callers; the garbage collector "
                     f"{s['gc_us_per_step']:.2f} us per step ({s['gc_collections']} collections)")
        for k, v in s["parts_us"].items():
            lines.append(f"  {v:8.2f} us  {k}  ({s['calls_per_step'].get(k, 1.0):g} per step)")
    return lines


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - a measurement
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--role"]:
        rest = argv[argv.index("--") + 1:] if "--" in argv else []
        head = argv[:argv.index("--")] if "--" in argv else argv
        return _role_main(argv[1], argv[argv.index("--out") + 1], rest, bare="--bare" in head, null="--null" in head)
    from bench.sitl import pick_cpu

    ap = argparse.ArgumentParser(prog="python -m bench.profile_lockstep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds (500 Hz)")
    ap.add_argument("--repeat", type=int, default=1, help="runs; the per-part figures are medians")
    ap.add_argument("--cpu", default="auto")
    ap.add_argument("--json", default=None, help="write the breakdown here")
    ap.add_argument("--bare", action="store_true",
                    help="no timers: only each process's CPU time per step in its loop (and the steps/s)")
    ap.add_argument("--base", default=None, help="also profile this commit, alternating with the working tree")
    ap.add_argument("--icount", action="store_true",
                    help="instructions per step of each process under valgrind (slow: minutes), two runs of 2 and 6 s")
    ap.add_argument("--null", action="store_true",
                    help="experiment: from t = 3 s the fc's stack.step and the simulator's World.step return at "
                         "once (constant motors, the same sample): what the loops and the link cost alone")
    a = ap.parse_args(argv)
    if a.base:
        return _paired(a)
    if a.icount:
        print(json.dumps(icount(Path(__file__).resolve().parent.parent), indent=1))
        return 0
    runs = []
    for _ in range(a.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(breakdown(_run(a.duration, pick_cpu(a.cpu), Path(tmp), a.bare, a.null)))
    b = runs[0] if len(runs) == 1 else _median(runs)
    print("\n".join(_fmt(b)))
    if a.json:
        Path(a.json).write_text(json.dumps(b, indent=1))
    return 0


def icount(tree: Path, seconds: tuple[float, float] = (2.0, 6.0)) -> dict:  # pragma: no cover - a measurement
    """Instructions per lockstep step of each process (valgrind's callgrind counts instructions,
    not seconds: nearly the same every run, whatever else the machine does). Two lockstep runs of
    different length, both processes under callgrind on one CPU, the vehicle on the ground (no
    take-off: no client); start-up and shut-down cancel out in the difference."""
    import re
    import signal
    import subprocess

    from mavlink_tools.launch import free_port

    def run(duration: float) -> tuple[int, int, int]:
        with tempfile.TemporaryDirectory() as tmp:
            ep = f"udp:127.0.0.1:{free_port()}"
            vg = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null"]
            pin = _pin0
            sim = subprocess.Popen(vg + [sys.executable, "-m", "sim_bridge.cli", "--listen", ep, "--scenario",
                                         "scenarios/mass_change.toml", "--speed", "0", "--duration", str(duration),
                                         "--quiet"], cwd=tree, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                   text=True, preexec_fn=pin)
            time.sleep(1.0)
            fc = subprocess.Popen(vg + [sys.executable, "-m", "fc.cli", "--sitl", "--sim", ep, "--gcs",
                                        f"udp:127.0.0.1:{free_port()}", "--quiet", "--param-file", "none",
                                        "--stats-file", f"{tmp}/s.json"], cwd=tree, stderr=subprocess.PIPE,
                                  stdout=subprocess.DEVNULL, text=True, preexec_fn=pin)
            try:
                _, se = sim.communicate(timeout=3600)
            finally:
                fc.send_signal(signal.SIGTERM)
                _, fe = fc.communicate(timeout=600)
            n = [int(re.search(r"Collected : (\d+)", e).group(1)) for e in (se, fe)]
            return n[0], n[1], json.loads(Path(f"{tmp}/s.json").read_text())["steps"]

    a, b = run(seconds[0]), run(seconds[1])
    steps = b[2] - a[2]
    return {"sim_instructions_per_step": round((b[0] - a[0]) / steps), "fc_instructions_per_step":
            round((b[1] - a[1]) / steps), "steps": [a[2], b[2]]}


def _pin0():
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def _paired(a) -> int:  # pragma: no cover - a measurement
    import shutil
    import subprocess

    root = Path(__file__).resolve().parent.parent
    tmp = Path(tempfile.mkdtemp(prefix="profile-"))
    base = tmp / "base"
    subprocess.run(["git", "worktree", "add", "--detach", "-q", str(base), a.base], cwd=root, check=True)
    try:
        shutil.copy(Path(__file__), base / "bench" / "profile_lockstep.py")
        if a.icount:
            res = {"base": icount(base), "head": icount(root)}
            print(json.dumps(res, indent=1))
            if a.json:
                Path(a.json).write_text(json.dumps({"base_rev": a.base, **res}, indent=1))
            return 0
        runs: dict = {"base": [], "head": []}
        for _ in range(a.repeat):
            for name, tree in (("base", base), ("head", root)):
                out = tmp / f"{name}.json"
                cmd = [sys.executable, "-m", "bench.profile_lockstep", "--duration", str(a.duration), "--cpu", a.cpu,
                       "--json", str(out)] + (["--bare"] if a.bare else []) + (["--null"] if a.null else [])
                subprocess.run(cmd, cwd=tree, check=True, capture_output=True, timeout=900)
                runs[name].append(json.loads(out.read_text()))
        med = {k: (v[0] if len(v) == 1 else _median(v)) for k, v in runs.items()}
        for name in ("base", "head"):
            print(f"== {name} ({a.base if name == 'base' else 'working tree'}), medians of {a.repeat} ==")
            print("\n".join(_fmt(med[name])) + "\n")
        if a.json:
            Path(a.json).write_text(json.dumps({"base_rev": a.base, **med, "runs": runs}, indent=1))
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=root)
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _median(runs: list[dict]) -> dict:
    out = dict(runs[0])
    out["steps_per_s"] = round(statistics.median(r["steps_per_s"] for r in runs))
    out["latency_us_p50"] = statistics.median(r["latency_us_p50"] for r in runs)
    for side in ("fc", "sim"):
        keys = runs[0][side]["parts_us"].keys()
        out[side] = dict(runs[0][side])
        out[side]["parts_us"] = {k: statistics.median(r[side]["parts_us"].get(k, 0.0) for r in runs) for k in keys}
        for k in ("cpu_us_per_step", "sys_us_per_step", "gc_us_per_step", "wrapper_ns"):
            out[side][k] = statistics.median(r[side][k] for r in runs)
    return out


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
