"""PX4 multi-vehicle SITL instances and remote ground stations, on the real processes.

* two vehicles at once: `sim-bridge -i N` + `fc --sitl -i N` and the same with N+1, each on its
  own ports (HIL 4560+N, GCS link 18570+N -> 14550, API link 14580+N -> 14540+N) with system id
  N+1; MAVSDK-style clients on 14540+N and 14541+N each see only their vehicle; one takes off
  while the other waits on the ground (ground truth);
* `--bind 0.0.0.0`: a ground station on another address (127.0.0.2, the stand-in for another
  host) that sends to the fc's GCS port is answered at the address it sent from; with the default
  `--bind 127.0.0.1` the same packets to 127.0.0.2 reach nothing.

The instance number is picked so that every port it implies is free on this machine.
"""
from __future__ import annotations

import json
import math
import random
import socket
import time

import pytest
from conftest import GcsClient, mean
from pymavlink.dialects.v20 import common as ML

PORTS = (4560, 18570, 14580, 14540)  # HIL, GCS local, API local, API remote: + N
ARMED = ML.MAV_MODE_FLAG_SAFETY_ARMED


def _free(port: int, addr: str = "0.0.0.0") -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((addr, port))
            except OSError:
                return False
    return True


def free_instances(count: int) -> int:
    """An instance number N such that N .. N+count-1 have all their PX4 SITL ports free."""
    rng = random.Random()
    for _ in range(200):
        # (fc -i: 0..249, system ids 1..250; from 12: instance 10's API port 14540 + 10 is 14550,
        # where every instance's QGC link sends, as in PX4, so a client there sees every vehicle)
        n = rng.randrange(12, 249 - count)
        if all(_free(base + k) for k in range(n, n + count) for base in PORTS):
            return n
    pytest.skip("no free block of PX4 SITL instance ports")


def start_instance(procs, n: int, tmp_path, *fc_args: str, duration: float = 40.0):
    csv = tmp_path / f"truth-{n}.csv"
    sim = procs(f"sim-bridge-{n}", "sim_bridge.cli", "-i", str(n), "--speed", "2", "--duration", str(duration),
                "--log", str(csv), "--status-interval", "0")
    fc = procs(f"fc-{n}", "fc.cli", "--sitl", "-i", str(n), "--status-interval", "0", *fc_args)
    return sim, fc, csv


def truth_up(csv) -> list[float]:
    lines = csv.read_text().splitlines()
    iz = lines[0].split(",").index("z")
    return [-float(ln.split(",")[iz]) for ln in lines[1:] if ln]


def test_two_instances_fly_independently(procs, tmp_path):
    n = free_instances(2)
    a_sim, a_fc, a_csv = start_instance(procs, n, tmp_path)
    b_sim, b_fc, b_csv = start_instance(procs, n + 1, tmp_path)
    a, b = GcsClient(14540 + n), GcsClient(14540 + n + 1)  # MAVSDK's default listener ports
    try:
        for cl, sysid in ((a, n + 1), (b, n + 2)):
            hb = cl.wait_heartbeat(20.0)
            assert hb is not None, a_fc.describe() + b_fc.describe()
            assert hb.get_srcSystem() == sysid
            # only its own vehicle on this port (no HEARTBEAT of the other sysid within 2 s)
            other = cl.recv_match("HEARTBEAT", 2.0, lambda m, s=sysid: m.get_srcSystem() != s)
            assert other is None, other
            p = None
            for _ in range(3):
                cl.mav.param_request_read_send(sysid, 1, b"MAV_SYS_ID", -1)
                p = cl.recv_match("PARAM_VALUE", 2.0, lambda m: m.param_id.rstrip("\x00") == "MAV_SYS_ID")
                if p is not None:
                    break
            assert p is not None and p.param_value != 0  # INT32, bytewise: read back as its bytes
        # A takes off (MIS_TAKEOFF_ALT with p7 NaN, then arms, as MAVSDK); B waits disarmed
        ack = a.command_long(ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, timeout=6.0)
        assert ack is not None and ack.result == ML.MAV_RESULT_ACCEPTED, ack
        ack = a.command_long(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=6.0)
        assert ack is not None and ack.result == ML.MAV_RESULT_ACCEPTED, ack
        t_end = time.monotonic() + 30.0
        up = 0.0
        while time.monotonic() < t_end:
            m = a.recv_match("GLOBAL_POSITION_INT", 1.0)
            if m is not None:
                up = m.relative_alt * 1e-3
                if up > 0.9:
                    break
        assert up > 0.9, a_fc.describe()
        hb_b = b.recv_match("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == n + 2)
        assert hb_b is not None and not hb_b.base_mode & ARMED
        a.drain(2.0)
        # judged by each simulator's ground truth
        up_a, up_b = truth_up(a_csv), truth_up(b_csv)
        assert mean(up_a[-200:]) > 0.9 and max(up_b) < 0.02, (max(up_a), max(up_b))
    finally:
        a.close()
        b.close()


class RawGcs:
    """A ground station on a chosen local address (127.0.0.x): raw UDP + pymavlink's codec."""

    def __init__(self, addr: str):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((addr, 0))
        self.sock.settimeout(0.2)
        self.mav = ML.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True

    def send(self, msg, to: tuple[str, int]) -> None:
        self.sock.sendto(msg.pack(self.mav), to)

    def recv_all(self, seconds: float) -> list:
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, _src = self.sock.recvfrom(4096)
            except OSError:
                continue
            out += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return out

    def close(self) -> None:
        self.sock.close()


def _can_bind(addr: str) -> bool:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((addr, 0))
        return True
    except OSError:
        return False


@pytest.mark.parametrize("bind,answered", [("0.0.0.0", True), ("127.0.0.1", False)])
def test_ground_station_on_another_address(procs, tmp_path, bind, answered):
    if not _can_bind("127.0.0.2"):
        pytest.skip("127.0.0.2 is not a local address here (Linux routes all of 127/8 to loopback)")
    n = free_instances(1)
    _sim, fc, _csv = start_instance(procs, n, tmp_path, "--bind", bind, duration=30.0)
    local = GcsClient(14540 + n)  # the API link, to know when the fc is up
    g = RawGcs("127.0.0.2")
    try:
        assert local.wait_heartbeat(20.0) is not None, fc.describe()
        to = ("127.0.0.2", 18570 + n)  # the fc's GCS port, reached at the host's other address
        got = []
        for _ in range(3):
            g.send(ML.MAVLink_heartbeat_message(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), to)
            g.send(ML.MAVLink_param_request_read_message(n + 1, 1, b"MAV_SYS_ID", -1), to)
            got += g.recv_all(1.0)
            if any(m.get_type() == "PARAM_VALUE" for m in got):
                break
        types = {m.get_type() for m in got}
        if answered:
            assert "PARAM_VALUE" in types and "HEARTBEAT" in types, (types, fc.describe())
            assert all(m.get_srcSystem() == n + 1 for m in got)
        else:
            assert not got, types
    finally:
        g.close()
        local.close()


def test_mavsdk_sees_two_systems_and_flies_one(procs, tmp_path):
    """One MAVSDK connection receiving two fcs (`-i 3` and `-i 4`: system ids 4 and 5, each on its
    own simulator): both systems are listed; system 4 arms, takes off and returns to launch through
    MAVSDK's action plugin while system 5 stays disarmed; judged by each simulator's ground truth."""
    pytest.importorskip("mavsdk")
    import subprocess
    import sys

    from conftest import ROOT, free_port, start_fc, start_sim

    port = free_port()
    csvs, sims = [], []
    for n in (3, 4):
        hil = f"udp:127.0.0.1:{free_port()}"
        csv = tmp_path / f"truth-{n}.csv"
        csvs.append(csv)
        sims.append(start_sim(procs, hil, "--speed", "2", "--duration", "90", "--log", str(csv),
                              "--status-interval", "0"))
        start_fc(procs, hil, port, "-i", str(n), "--status-interval", "0")
    try:
        r = subprocess.run([sys.executable, "-m", "mavlink_tools.mavsdk_multi", "--url", f"udpin://127.0.0.1:{port}",
                            "--systems", "2", "--fly", "4"], capture_output=True, text=True, timeout=120, cwd=ROOT,
                           start_new_session=True)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"MAVSDK run exceeded its hard timeout\n{exc.stdout}")
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("ok ", "FAIL ", "SUMMARY "))]
    assert r.returncode == 0, "\n".join(lines) + r.stderr[-2000:]
    summary = json.loads(next(ln for ln in lines if ln.startswith("SUMMARY "))[8:])
    assert summary["sysids"] == [4, 5]
    for sim in sims:
        sim.stop()  # (the truth CSVs complete)
    up_a, up_b = truth_up(csvs[0]), truth_up(csvs[1])
    assert max(up_a) > 0.9 and up_a[-1] < 0.05 and max(up_b) < 0.02, (max(up_a), up_a[-1], max(up_b))
