"""Thousands of hostile packets at a FLYING `fc --sitl` (real sim-bridge + real fc, lockstep over UDP,
the conftest fixtures): every ground-station class at its GCS socket, every HIL class at its HIL
socket from another address, and -- with CAP_NET_RAW -- the parser classes with the simulator's own
address forged. Then: the vehicle still held its altitude (simulator ground truth), still answers
commands, no control step was lost (every HIL_SENSOR answered exactly once: the simulator resent
nothing), and nothing raised inside the fc. `make robust` runs the same campaign with 100 000."""
from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from conftest import mean  # noqa: E402
from test_sitl import _arm_and_takeoff  # noqa: E402

from bench.fuzzsitl import FuzzTarget, fc_hil_address, fuzz, sim_done  # noqa: E402

SCENARIO = ROOT / "scenarios" / "robust_fuzz.toml"
N_PACKETS = 4000
HOLD = (4 << 16) | (3 << 24)


def _wait_hold(c, alt: float, timeout: float = 30.0) -> int:
    """Wait for HOLD near ``alt``; returns the vehicle's time_boot_ms then."""
    end = time.monotonic() + timeout
    held = False
    while time.monotonic() < end:
        m = c.recv(0.1)
        if m is None:
            continue
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            held = m.custom_mode == HOLD
        if held and m.get_type() == "LOCAL_POSITION_NED" and abs(-m.z - alt) < 0.05:
            return m.time_boot_ms
    raise AssertionError(f"never held {alt} m: {c.statustext[-5:]}")


def _udp_drops(port: int) -> int:
    """The kernel's drop counter of the IPv4 UDP socket bound to ``port`` (/proc/net/udp, Linux;
    0 where it cannot be read)."""
    try:
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                col = line.split()
                if int(col[1].rsplit(":", 1)[1], 16) == port:
                    return int(col[-1])
    except (OSError, ValueError, IndexError, StopIteration):
        pass
    return 0


def _now_ms(c, timeout: float = 5.0) -> int:
    m = c.recv_match("LOCAL_POSITION_NED", timeout=timeout)
    assert m is not None
    return m.time_boot_ms


def test_hostile_packets_at_a_flying_vehicle(sitl):
    # --resend-ms 1000: a resend here means a sample left unanswered for a second (under the fuzz
    # load a reply may take longer than the default 50 ms; that is a resend, not a lost step)
    s = sitl(scenario=SCENARIO, duration=3600.0, fc_args=["--quiet"], sim_args=["--resend-ms", "1000"])
    c = s.gcs
    _arm_and_takeoff(s, 1.0)
    t_hold = _wait_hold(c, 1.0)
    while _now_ms(c) < t_hold + 6000:  # 6 s of simulated hover before the fuzzing (the last 2: the reference)
        pass
    fc_gcs = next(iter(c.conn.clients))  # the fc's ground-station socket (udpin learnt it)
    fc_hil = fc_hil_address(s.sim.out())
    assert fc_hil is not None, s.sim.out()
    sim_port = int(s.hil.rsplit(":", 1)[1])
    target = FuzzTarget(gcs=fc_gcs, hil=fc_hil, sim=("127.0.0.1", sim_port))
    t_a = _now_ms(c)

    def pump():
        while c.recv(0.0) is not None:
            pass

    res = fuzz(target, N_PACKETS, seed=3, rate=6000.0, pump=pump)
    t_b = _now_ms(c)
    kernel_drops = _udp_drops(fc_hil[1])  # datagrams the kernel dropped at the fc's full HIL socket
    print(f"{res.total} hostile datagrams in {res.wall_s:.1f} s ({len(res.sent)} classes, "
          f"forged simulator address: {res.spoofing}); simulated {1e-3 * (t_b - t_a):.1f} s")
    assert s.fc.alive() and s.sim.alive(), s.describe()

    # still answering commands
    for cmd, p in ((512, (148,)), (211, (1, 0)), (511, (30, 100000))):
        ack = c.command_long(cmd, *p, timeout=3.0)
        assert ack is not None and ack.result == 0, (cmd, ack, c.statustext[-5:])
    texts = " ".join(c.statustext)
    assert "GCS link:" in texts  # the first of each kind was announced
    st = c.recv_match("SYS_STATUS", timeout=5.0)
    assert st is not None and st.errors_comm > 0
    # land, then stop both processes and look at what they counted
    ack = c.command_long(21, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, timeout=3.0)
    assert ack is not None and ack.result == 0
    end = time.monotonic() + 30
    while time.monotonic() < end:
        m = c.recv_match("HEARTBEAT", timeout=1.0, condition=lambda m: m.get_srcComponent() == 1)
        if m is not None and not m.base_mode & 128:
            break
    else:
        raise AssertionError("did not land and disarm")
    assert s.sim.stop(signal.SIGTERM) == 0
    assert s.fc.stop(signal.SIGTERM) == 0
    done = sim_done(s.sim.out())
    st = json.loads(s.stats.read_text())
    assert done is not None, s.sim.out()
    # lockstep: nothing resent, every sample answered once (the last one may be answered, not integrated)
    assert done["resends"] == 0 and st["duplicates"] == 0, (done, st)
    assert st["steps"] - done["steps"] in (0, 1), (done["steps"], st["steps"])
    assert not st["faults"], st["faults"]  # nothing raised inside the fc
    n_hil = sum(v for k, v in res.sent.items() if k.startswith("hil:"))
    # dropped by address, before parsing; what a loaded machine's kernel dropped at the full socket
    # buffer never reached the fc (lockstep lost nothing: no resend above)
    assert st["hil"]["foreign"] + kernel_drops >= n_hil * 0.95, (st["hil"], kernel_drops, n_hil)
    if res.spoofing:
        assert st["hil"]["bad"] > 0  # the forged ones reached the parser, which counted them
    # the vehicle held its altitude through it (ground truth)
    truth = s.truth()
    ref = mean(-z for t, z in zip(truth["t"], truth["z"]) if (t_a - 2000) * 1e-3 <= t < t_a * 1e-3)
    during = [-z for t, z in zip(truth["t"], truth["z"]) if t_a * 1e-3 <= t <= t_b * 1e-3]
    assert during, "no ground truth during the fuzzing"
    dev = max(abs(a - ref) for a in during)
    dev_sp = max(abs(a - 1.0) for a in during)
    print(f"altitude {ref:.3f} m before; worst deviation during the fuzzing {100 * dev:.2f} cm "
          f"({100 * dev_sp:.2f} cm from the 1 m setpoint)")
    assert dev < 0.05 and dev_sp < 0.05
    assert "Traceback" not in s.fc.err() + s.sim.err()
