"""What this machine allows a two-process lockstep, measured in the same run as the lockstep itself
(issue 16):

- ``udp_pingpong_rt_per_s``: a bare UDP ping-pong between two processes pinned like the lockstep
  pair (``bench.sitl.pick_cpu``: both on one CPU by default), blocking ``recvfrom`` on both sides,
  datagrams of the lockstep's sizes (a HIL_SENSOR frame one way, a HIL_ACTUATOR_CONTROLS frame the
  other): what the kernel and the interpreter's socket calls cost per round trip, nothing of ours;
- ``core_steps_per_s``: the bare in-process step, plant + sensors + estimator + controller + mixer
  with no commander, ground-station link or logging (``sim_bridge.inprocess.core_steps_per_s``,
  mass_change): the work a lockstep step cannot avoid;
- ``lockstep_limit_steps_per_s`` = 1 / (1 / ping-pong + 1 / core): one round trip plus one core
  step per lockstep step, strictly serial; ``lockstep_vs_limit`` (bench.sitl) divides the
  lockstep's steps/s by it.

    python -m bench.limit [--repeat N] [--seconds S] [--cpu auto|none|N] [--codec-work K ...]

``--codec-work K``: the same ping-pong with K units of the fc's per-sample codec work on each side
per round trip (decode a HIL_SENSOR with ``sensor_payload``, fill a SensorSample, encode a
HIL_ACTUATOR_CONTROLS), and that work timed warm in a loop: what the work costs right after a
context switch against what it costs warm (docs/BENCHMARKS.md, "Speed toward the machine's limit").
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "mass_change.toml"
PING_BYTES = 77  # HIL_SENSOR as sim-bridge sends it (65-byte payload, trailing zeros trimmed, + 12)
PONG_BYTES = 93  # HIL_ACTUATOR_CONTROLS armed (81-byte payload + 12)

# K units of the fc's per-sample codec work (sys.argv[-1]); glue() does them
_WORK = r"""
import sys
K = int(sys.argv[-1])
if K:
    from fc.links import hil
    from fc.messages import ActuatorCommand, SensorSample
    _c = hil.Codec(1, 1)
    _s = SensorSample(time_us=2000, az=-9.8, abs_pressure_hpa=1000.0)
    _cmd = ActuatorCommand(armed=True, u=[0.5, 0.5, 0.5, 0.5])
    _buf = _c.encode_sensor(_s)
    _dec = hil.sensor_payload
def glue():
    for _ in range(K):
        s = _s
        (s.time_us, s.ax, s.ay, s.az, s.gx, s.gy, s.gz, s.mx, s.my, s.mz, s.abs_pressure_hpa, _, s.pressure_alt_m,
         s.temperature_c, fu, _) = _dec(_buf)
        _cmd.time_us = s.time_us
        _c.encode_controls(_cmd)
"""
# the echo side: a blocking socket, recvfrom -> sendto, until the parent closes its stdin
_ECHO = _WORK + r"""
import socket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
reply = bytes(int(sys.argv[1]))
s.settimeout(5.0)
recvfrom, sendto = s.recvfrom, s.sendto
try:
    while True:
        data, addr = recvfrom(2048)
        if len(data) == 1:
            break
        if K:
            glue()
        sendto(reply, addr)
except OSError:
    pass
"""
# the timing side: round trips for ``seconds`` of wall time (after a short warm-up)
_PING = _WORK + r"""
import json, socket, time
port, n_ping, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.connect(("127.0.0.1", port))
s.settimeout(5.0)
ping = bytes(n_ping)
send, recv, pc = s.send, s.recv, time.perf_counter
warm = None
if K:
    t0 = pc()
    for _ in range(5000):
        glue()
    warm = (pc() - t0) / 5000 * 1e6
for _ in range(2000):
    send(ping); recv(2048)
    if K:
        glue()
n = 0
t0 = pc()
end = t0 + seconds
while True:
    for _ in range(1000):
        send(ping); recv(2048)
        if K:
            glue()
    n += 1000
    t = pc()
    if t >= end:
        break
s.send(b"x")
print(json.dumps({"rt_per_s": n / (t - t0), "work_warm_us": warm}))
"""


def _pin(cpu: int | None):
    return (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None


def udp_pingpong(seconds: float = 2.0, cpu: int | tuple[int, int] | None = None, work: int = 0,
                 full: bool = False):
    """Round trips per second of a bare UDP ping-pong between two processes, pinned as the lockstep
    pair: both on ``cpu``, or ``(sim CPU, fc CPU)`` (the pinging side where the simulator runs, the
    echo where the fc runs), or left to the scheduler (None); ``work``: units of codec work per
    side and round trip (``full``: the result dict, with the work's warm cost in us)."""
    ping_cpu, echo_cpu = cpu if isinstance(cpu, tuple) else (cpu, cpu)
    echo = subprocess.Popen([sys.executable, "-c", _ECHO, str(PONG_BYTES), str(work)], stdout=subprocess.PIPE,
                            text=True, preexec_fn=_pin(echo_cpu), cwd=ROOT)
    try:
        port = int(echo.stdout.readline())
        r = subprocess.run([sys.executable, "-c", _PING, str(port), str(PING_BYTES), str(seconds), str(work)],
                           capture_output=True, text=True, timeout=seconds + 60, preexec_fn=_pin(ping_cpu),
                           cwd=ROOT)
        if r.returncode != 0:
            raise RuntimeError(f"ping-pong failed: {r.stderr.strip().splitlines()[-1:]}")
        res = json.loads(r.stdout.strip().splitlines()[-1])
        return res if full else res["rt_per_s"]
    finally:
        try:
            echo.wait(timeout=10)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()


_CORE = r"""
import json, sys
from sim_bridge.inprocess import core_steps_per_s
from sim_bridge.scenario import load_scenario
print(json.dumps({"steps_per_s": core_steps_per_s(load_scenario(sys.argv[1]), float(sys.argv[2]))}))
"""


def core_speed(seconds: float = 20.0, cpu: int | None = None) -> float:
    """The bare in-process step's rate (steps/s), in a fresh process (on ``cpu`` if given)."""
    r = subprocess.run([sys.executable, "-c", _CORE, str(SCENARIO), str(seconds)], capture_output=True, text=True,
                       timeout=600, cwd=ROOT, preexec_fn=_pin(cpu))
    if r.returncode != 0:
        raise RuntimeError(f"core loop failed: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])["steps_per_s"]


def limit_of(pingpong: float, core: float) -> float:
    """Lockstep steps/s if a step cost exactly one round trip plus one core step."""
    return 1.0 / (1.0 / pingpong + 1.0 / core)


def measure(repeat: int = 3, cpu: int | None = None, pingpong_s: float = 2.0, core_s: float = 20.0) -> dict:
    """The limit's figures, medians of ``repeat`` runs (alternating ping-pong and core)."""
    pp, co = [], []
    for _ in range(repeat):
        pp.append(udp_pingpong(pingpong_s, cpu))
        co.append(core_speed(core_s, cpu))
    p, c = statistics.median(pp), statistics.median(co)
    return {"udp_pingpong_rt_per_s": round(p), "core_steps_per_s": round(c),
            "lockstep_limit_steps_per_s": round(limit_of(p, c)),
            "udp_pingpong_rt_us": round(1e6 / p, 1), "core_step_us": round(1e6 / c, 1)}


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - a measurement
    from bench.sitl import pick_cpu

    ap = argparse.ArgumentParser(prog="python -m bench.limit", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=2.0, help="wall seconds per ping-pong run")
    ap.add_argument("--core-seconds", type=float, default=20.0, help="simulated seconds per core run")
    ap.add_argument("--cpu", default="auto", help="auto (default): both processes on one CPU; none; or a CPU number")
    ap.add_argument("--codec-work", type=int, nargs="*", default=None, metavar="K",
                    help="ping-pong with K units of codec work per side (several K: one run each, interleaved)")
    a = ap.parse_args(argv)
    if a.codec_work:
        rows: dict = {k: [] for k in a.codec_work}
        for _ in range(a.repeat):
            for k in a.codec_work:
                rows[k].append(udp_pingpong(a.seconds, pick_cpu(a.cpu), k, full=True))
        out = {}
        for k, rs in rows.items():
            rt = statistics.median(1e6 / r["rt_per_s"] for r in rs)
            warm = statistics.median(r["work_warm_us"] for r in rs) if k else 0.0
            out[f"work {k}"] = {"round_trip_us": round(rt, 1), "work_warm_us_per_side": round(warm, 2)}
        print(json.dumps(out, indent=1))
        return 0
    print(json.dumps(measure(a.repeat, pick_cpu(a.cpu), a.seconds, a.core_seconds), indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
