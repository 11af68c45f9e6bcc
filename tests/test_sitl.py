"""SITL end to end: the HIL lockstep contract of each side on its own (a fake fc against the real
`sim-bridge`, a fake simulator against the real `fc --sitl`), then real flights of the two real
processes judged from the simulator's ground truth, and the CLI error paths."""
from __future__ import annotations

import json
import math
import signal
import socket
import time

import pytest
from conftest import GcsClient, free_port, mean, start_fc, start_sim

from fc.links import hil
from fc.messages import FIELDS_ACCEL, FIELDS_GYRO, ActuatorCommand

pytestmark = pytest.mark.timeout(120)

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21


# -- raw MAVLink over UDP, for the fake peers --------------------------------------------------
class RawPeer:
    """A bare UDP socket speaking MAVLink through hil.Codec."""

    def __init__(self, sysid: int, compid: int, bind_port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.codec = hil.Codec(sysid, compid)
        self.rx = hil.Codec(0, 0)
        self.last_addr = None

    def send(self, msg, addr) -> None:
        self.sock.sendto(self.codec.pack(msg), addr)

    def send_raw(self, data: bytes, addr) -> None:
        self.sock.sendto(data, addr)

    def recv(self, timeout: float) -> list:
        """Every message that arrives within ``timeout`` s of silence-free waiting (first wait
        up to timeout, then drain what is queued)."""
        out = []
        self.sock.settimeout(timeout)
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return out
        self.last_addr = addr
        out += self.rx.feed(data, datagram=True)
        self.sock.settimeout(0)
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, TimeoutError):
                break
            out += self.rx.feed(data, datagram=True)
        return out

    def collect(self, seconds: float) -> list:
        end = time.monotonic() + seconds
        out = []
        while time.monotonic() < end:
            out += self.recv(max(0.001, end - time.monotonic()))
        return out

    def wait_for(self, pred, timeout: float) -> tuple:
        """(first message with pred(m), every message seen meanwhile)."""
        seen = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.recv(max(0.001, end - time.monotonic())):
                seen.append(m)
                if pred(m):
                    return m, seen
        return None, seen

    def close(self) -> None:
        self.sock.close()


def _is(mid):
    return lambda m: m.get_msgId() == mid


def _no_traceback(p):
    assert "Traceback" not in p.err(), p.describe()


# -- contract: a fake fc against the real sim-bridge ------------------------------------------
def test_sim_bridge_lockstep_contract(procs, free_udp_port):
    ep = ("127.0.0.1", free_udp_port)
    sim = start_sim(procs, f"udp:127.0.0.1:{free_udp_port}", "--speed", "0", "--duration", "0",
                    "--truth-rate", "50", "--status-interval", "0")
    fc = RawPeer(1, 1)
    stranger = RawPeer(1, 1)
    try:
        # nothing is sent before the fc's HEARTBEAT; the first HIL_SENSOR follows it
        first = None
        end = time.monotonic() + 15
        while first is None and time.monotonic() < end:
            fc.send(hil.heartbeat_msg(), ep)
            first, _ = fc.wait_for(_is(hil.MSG_HIL_SENSOR), 0.3)
        assert first is not None, sim.describe()
        assert (first.get_srcSystem(), first.get_srcComponent()) == (1, 51)
        assert first.time_usec == 0 and first.id == 0
        fu = first.fields_updated
        assert hil.whole_groups(fu) == fu and fu & (FIELDS_ACCEL | FIELDS_GYRO) == FIELDS_ACCEL | FIELDS_GYRO
        assert first.zacc == pytest.approx(-9.8, abs=0.05)  # specific force FRD at rest
        assert 900.0 < first.abs_pressure < 1013.25  # hPa at 488 m AMSL
        # lockstep: no reply, no step -- only the same sample again, every --resend-ms (50 ms) of
        # wall time, two copies a time (SPEC "HIL link faults")
        again = [m for m in fc.collect(0.3) if m.get_msgId() == hil.MSG_HIL_SENSOR]
        assert {m.time_usec for m in again} == {0}, [m.time_usec for m in again]
        assert 4 <= len(again) <= 2 * 8, len(again)  # 50, 75, 125, 175, 225, 275 ms: 6 rounds of 2
        # a stale reply (wrong time_usec) and a reply from another socket do not step it either
        arm = ActuatorCommand(time_us=123456, u=[0.0] * 4, armed=True)
        fc.send(hil.cmd_to_msg(arm), ep)
        arm.time_us = 0
        stranger.send(hil.cmd_to_msg(arm), ep)
        seen = fc.collect(0.8)  # (and after 1 s without an answer, a warning says so)
        assert {m.time_usec for m in seen if m.get_msgId() == hil.MSG_HIL_SENSOR} == {0}, seen
        # the right answer steps exactly once
        sensors, gps, truth = [0], [], []
        order_ok = True
        pending_gps_time = None
        replies = 0
        t_start = time.perf_counter()
        u = 0.75  # a little above hover: it climbs
        cmd = ActuatorCommand(armed=True, u=[u] * 4)
        want = 0
        while want < 1000 * 2000:
            cmd.time_us = want
            fc.send(hil.cmd_to_msg(cmd), ep)
            replies += 1
            nxt = None
            while nxt is None:
                ms = fc.recv(2.0)
                assert ms, f"no HIL_SENSOR after the reply to {want}\n" + sim.describe()
                for m in ms:
                    mid = m.get_msgId()
                    if mid == hil.MSG_HIL_SENSOR:
                        if m.time_usec == want:
                            continue  # a resend of the sample just answered (this reply was late)
                        assert nxt is None, "two HIL_SENSOR for one reply"
                        nxt = m
                        if pending_gps_time is not None and pending_gps_time != m.time_usec:
                            order_ok = False
                        pending_gps_time = None
                    elif mid == hil.MSG_HIL_GPS:
                        gps.append(m)
                        pending_gps_time = m.time_usec
                    elif mid == hil.MSG_HIL_STATE_QUATERNION:
                        truth.append(m)
            assert nxt.time_usec == want + 2000, (want, nxt.time_usec)  # 500 Hz, only increases
            sensors.append(nxt.time_usec)
            want = nxt.time_usec
        steps_per_s = 1000 / (time.perf_counter() - t_start)
        print(f"sim-bridge with a trivial fc: {steps_per_s:.0f} steps/s")
        assert order_ok, "HIL_GPS must come right before the HIL_SENSOR of the same step"
        assert 19 <= len(gps) <= 21  # 10 Hz over 2 s
        g = gps[-1]
        assert g.fix_type == 3 and g.vd < 0  # climbing: negative down velocity, cm/s
        assert 95 <= len(truth) <= 102  # 50 Hz over 2 s
        assert all(a.time_usec < b.time_usec for a, b in zip(truth, truth[1:]))
        tr = hil.msg_to_truth(truth[-1])
        assert tr.altitude > 0.2 and tr.vz < 0  # it climbed (NED z up is negative)
    finally:
        fc.close()
        stranger.close()
    sim.send_signal(signal.SIGINT)
    assert sim.wait(5) == 0
    _no_traceback(sim)
    assert "resending HIL_SENSOR" in sim.err()


def test_sim_bridge_realtime_free_runs_with_last_controls(procs, free_udp_port):
    ep = ("127.0.0.1", free_udp_port)
    sim = start_sim(procs, f"udp:127.0.0.1:{free_udp_port}", "--realtime", "--duration", "1.0",
                    "--status-interval", "0")
    fc = RawPeer(1, 1)
    try:
        first = None
        end = time.monotonic() + 15
        while first is None and time.monotonic() < end:
            fc.send(hil.heartbeat_msg(), ep)
            first, _ = fc.wait_for(_is(hil.MSG_HIL_SENSOR), 0.3)
        assert first is not None, sim.describe()
        t0 = time.monotonic()
        msgs = fc.collect(0.5)  # no replies at all: it keeps going on the wall clock
        n = sum(1 for m in msgs if m.get_msgId() == hil.MSG_HIL_SENSOR)
        assert 100 <= n <= 320, n  # about 250 in 0.5 s at 500 Hz (loose: shared CPUs)
    finally:
        fc.close()
    assert sim.wait(5) == 0
    assert time.monotonic() - t0 < 3.0
    _no_traceback(sim)


def test_sim_bridge_speed_paces_lockstep(procs, free_udp_port):
    """--speed 4: 1 s of simulated time takes about 0.25 s of wall time, replies permitting."""
    ep = ("127.0.0.1", free_udp_port)
    sim = start_sim(procs, f"udp:127.0.0.1:{free_udp_port}", "--speed", "4", "--duration", "1.0",
                    "--status-interval", "0", "--truth-rate", "0")
    fc = RawPeer(1, 1)
    try:
        first = None
        end = time.monotonic() + 15
        while first is None and time.monotonic() < end:
            fc.send(hil.heartbeat_msg(), ep)
            first, _ = fc.wait_for(_is(hil.MSG_HIL_SENSOR), 0.3)
        assert first is not None, sim.describe()
        t0 = time.monotonic()
        cmd = ActuatorCommand(time_us=0)
        n = 0
        while sim.alive() and time.monotonic() - t0 < 5:
            fc.send(hil.cmd_to_msg(cmd), ep)
            m, seen = fc.wait_for(_is(hil.MSG_HIL_SENSOR), 0.3)
            assert not any(x.get_msgId() == hil.MSG_HIL_STATE_QUATERNION for x in seen)  # --truth-rate 0
            if m is None:
                break
            cmd.time_us = m.time_usec
            n += 1
            wall = time.monotonic() - t0
    finally:
        fc.close()
    assert sim.wait(5) == 0 and n == 499
    assert 0.22 < wall < 1.0, wall  # 0.998 s / 4 = 0.25 s (as fast as possible: < 0.15 s)


# -- contract: a fake simulator against the real fc --------------------------------------------
def _world(scenario_text: str | None = None, tmp_path=None):
    from sim_bridge.scenario import Scenario, load_scenario
    from sim_bridge.world import World

    if scenario_text:
        p = tmp_path / "fake.toml"
        p.write_text(scenario_text)
        return World(load_scenario(p))
    return World(Scenario())


def test_fc_lockstep_contract(procs, tmp_path):
    hil_port, gcs_port = free_port(), free_port()
    stats = tmp_path / "stats.json"
    sim = RawPeer(1, 51, bind_port=hil_port)
    gcs = GcsClient(gcs_port)
    fc = start_fc(procs, f"udp:127.0.0.1:{hil_port}", gcs_port, "--stats-file", str(stats), "--status-interval", "0")
    world = _world()
    try:
        hb, _ = sim.wait_for(_is(hil.MSG_HEARTBEAT), 20.0)  # PX4: a HEARTBEAT first
        assert hb is not None, fc.describe()
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.autopilot) == (1, 1, 12)
        fc_addr = sim.last_addr
        replies: list = []
        gcs_seen: list = []

        def step(cmd_u=None) -> object:
            """One lockstep step: (GPS,) HIL_SENSOR -> exactly one reply echoing its time."""
            gps = world.gps_due()
            if gps is not None:
                sim.send(hil.gps_to_msg(gps), fc_addr)
            sim.send(hil.sensor_to_msg(state["sample"]), fc_addr)
            rep = None
            end = time.monotonic() + 3.0
            while rep is None and time.monotonic() < end:
                for m in sim.recv(0.5):
                    if m.get_msgId() == hil.MSG_HIL_ACTUATOR_CONTROLS:
                        assert rep is None, "two replies to one HIL_SENSOR"
                        rep = m
            assert rep is not None, f"no reply to time_usec {state['sample'].time_us}\n" + fc.describe()
            assert rep.time_usec == state["sample"].time_us  # echoes the sample it answers
            assert rep.flags & 1  # lockstep
            assert (rep.get_srcSystem(), rep.get_srcComponent()) == (1, 1)
            replies.append(rep)
            c = hil.msg_to_cmd(rep)
            state["sample"] = world.step(c.u, c.gripper)
            while True:  # the ground station, without blocking the loop
                m = gcs.recv(0.0)
                if m is None:
                    break
                gcs_seen.append(m)
            return rep

        state = {"sample": world.first_sample()}
        t0 = time.perf_counter()
        for _ in range(1000):
            rep = step()
            assert rep.mode == 1 and not rep.mode & 128  # disarmed: no armed bit ...
            assert list(rep.controls) == [0.0] * 16  # ... and all channels zero
        print(f"fc with a fake simulator: {1000 / (time.perf_counter() - t0):.0f} steps/s")
        # no extra replies
        assert [m for m in sim.collect(0.2) if m.get_msgId() == hil.MSG_HIL_ACTUATOR_CONTROLS] == []
        last = replies[-1].time_usec
        # the simulator resending a sample (lost reply) gets the same reply, without a new step
        dup = world.first_sample()
        dup.time_us = last
        sim.send(hil.sensor_to_msg(dup), fc_addr)
        again = [m for m in sim.collect(0.3) if m.get_msgId() == hil.MSG_HIL_ACTUATOR_CONTROLS]
        assert len(again) == 1 and again[0].time_usec == last
        # an older sample is ignored; so are samples from someone else, and garbage
        dup.time_us = last - 2000
        sim.send(hil.sensor_to_msg(dup), fc_addr)
        stranger = RawPeer(1, 51)
        dup.time_us = last + 1000
        stranger.send(hil.sensor_to_msg(dup), fc_addr)
        sim.send_raw(b"\xfd\x10garbage" * 20, fc_addr)
        sim.send_raw(bytes(range(256)), fc_addr)
        assert [m for m in sim.collect(0.3) if m.get_msgId() == hil.MSG_HIL_ACTUATOR_CONTROLS] == []
        assert stranger.collect(0.1) == []
        stranger.close()
        assert fc.alive()
        # the fc's clock is the simulator's: time_boot_ms of its GCS messages is simulated time
        timed = [m for m in gcs_seen if hasattr(m, "time_boot_ms")]
        assert timed, "no timed GCS message"
        assert all(0 <= m.time_boot_ms <= last // 1000 + 1 for m in timed)
        assert max(m.time_boot_ms for m in timed) > last // 1000 - 1000
        # arm from the ground station: the armed bit appears, motors idle; disarm: zeros again
        ack = None
        for k in range(600):
            if k % 50 == 0:
                gcs.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            rep = step()
            for m in gcs_seen:
                if m.get_type() == "COMMAND_ACK" and m.command == MAV_CMD_COMPONENT_ARM_DISARM:
                    ack = m
            if ack is not None and ack.result == 0 and rep.mode & 128:
                break
        assert ack is not None and ack.result == 0, (ack, [m.text for m in gcs_seen if m.get_type() == "STATUSTEXT"])
        for _ in range(5):
            rep = step()
        assert rep.mode == 129 and all(0.0 < c <= 0.2 for c in rep.controls[:4])  # armed, idling on the ground
        gcs_seen.clear()
        gcs.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        for _ in range(300):
            rep = step()
            if not rep.mode & 128:
                break
        assert rep.mode == 1 and list(rep.controls) == [0.0] * 16
        # SIGTERM: zero motors sent, clean exit, statistics written
        fc.send_signal(signal.SIGTERM)
        bye, _ = sim.wait_for(_is(hil.MSG_HIL_ACTUATOR_CONTROLS), 5.0)
        assert bye is not None and bye.mode == 1 and list(bye.controls) == [0.0] * 16
        assert fc.wait(5) == 0
    finally:
        sim.close()
        gcs.close()
    _no_traceback(fc)
    st = json.loads(stats.read_text())
    assert st["steps"] >= 1006 and st["duplicates"] == 1 and st["stale"] == 1 and not st["faults"]
    assert st["hil"]["foreign"] >= 1 and st["hil"]["bad"] >= 1
    assert st["latency_us"]["p50"] > 0 and st["latency_us"]["p99"] >= st["latency_us"]["p50"]
    print(f"fc latency sensor->actuator: p50 {st['latency_us']['p50']} us, p99 {st['latency_us']['p99']} us")


# -- real flights ------------------------------------------------------------------------------
def _arm_and_takeoff(s, alt: float, timeout: float = 20.0) -> None:
    """Arm (retrying until the preflight checks pass) and take off to ``alt`` m above home."""
    c = s.gcs
    end = time.monotonic() + timeout
    ack = None
    while time.monotonic() < end:
        ack = c.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=1.0)
        if ack is not None and ack.result == 0:
            break
        time.sleep(0.05)
    assert ack is not None and ack.result == 0, f"arm refused: {ack} {c.statustext}\n" + s.describe()
    c.mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE HOME_POSITION
    home = c.recv_match("HOME_POSITION", 3.0)
    assert home is not None, s.describe()
    p7 = home.altitude / 1000.0 + alt  # NAV_TAKEOFF's p7 is AMSL (PX4)
    ack = c.command_long(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, p7, timeout=2.0)
    assert ack is not None and ack.result == 0, f"takeoff refused: {ack} {c.statustext}\n" + s.describe()


def _fly_until_sim_exits(s, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while s.sim.alive() and time.monotonic() < end:
        s.gcs.recv(0.05)
    assert not s.sim.alive(), "sim-bridge did not finish\n" + s.describe()
    assert s.sim.returncode == 0, s.describe()


def _liftoff(truth: dict) -> float:
    return next((t for t, z in zip(truth["t"], truth["z"]) if z < -0.05), math.nan)


def _hover_check(truth: dict, alt: float, t_from: float, t_to: float, tol: float = 0.1) -> float:
    zs = [-z for t, z in zip(truth["t"], truth["z"]) if t_from <= t <= t_to]
    assert zs, "no ground truth in the window"
    m = mean(zs)
    assert abs(m - alt) < tol and max(zs) - min(zs) < 2 * tol, (m, min(zs), max(zs))
    return m


def _stop_fc(s) -> dict:
    rc = s.fc.stop(signal.SIGTERM)
    assert rc == 0, s.describe()
    _no_traceback(s.fc)
    _no_traceback(s.sim)
    return json.loads(s.stats.read_text())


def test_takeoff_and_hover_udp(sitl, tmp_path):
    logs = tmp_path / "logs"
    s = sitl(duration=18.0, fc_args=["--log-dir", str(logs)])
    _arm_and_takeoff(s, 2.0)
    _fly_until_sim_exits(s)
    truth = s.truth()
    assert truth["t"][0] == 0.0 and len(truth["t"]) == 18 * 500  # one row per step
    m = _hover_check(truth, 2.0, 13.0, 18.0)
    st = _stop_fc(s)
    print(f"hover UDP: lift-off at t={_liftoff(truth):.2f} s, true altitude {m:.3f} m; fc {st['steps_per_s']:.0f} steps/s, latency p50 "
          f"{st['latency_us']['p50']} us p99 {st['latency_us']['p99']} us (to sendto returned: p50 "
          f"{st['latency_incl_sendto_us']['p50']} us p99 {st['latency_incl_sendto_us']['p99']} us)")
    assert st["steps"] == 18 * 500 and st["stale"] == 0 and not st["faults"]
    # the fc's ULog: one record per armed step, stamped with the simulator's time
    from mavlink_tools.logs import latest_log, load_flight

    log = load_flight(latest_log(logs))
    armed = log["armed"] > 0
    assert armed.sum() > 0.5 * 18 * 500
    t_us = log["timestamp"][armed]
    assert (t_us % 2000 == 0).all() and t_us[-1] == 17_998_000
    assert abs(-log["z"][armed][-1] - 2.0) < 0.15  # the estimate agrees with the truth


def test_log_ab_measures_logging_within_one_run(sitl, tmp_path):
    """fc --log-ab S (the logging-cost benchmark): the log is kept in every other window of S s of
    wall time; the stats give steps and wall time with and without, and the log holds about half
    the armed steps (whole windows, stamped in order)."""
    logs = tmp_path / "logs"
    s = sitl(duration=30.0, fc_args=["--log-dir", str(logs), "--log-ab", "0.05"])
    _arm_and_takeoff(s, 1.0)
    _fly_until_sim_exits(s)
    st = _stop_fc(s)
    ab = st["log_ab"]
    assert ab["window_s"] == pytest.approx(0.05)
    on, off = ab["on"], ab["off"]
    assert on["windows"] >= 2 and off["windows"] >= 2 and abs(on["windows"] - off["windows"]) <= 1, ab
    assert on["steps"] > 0 and off["steps"] > 0 and on["steps"] + off["steps"] <= st["steps"]
    assert on["steps_per_s"] > 0 and off["steps_per_s"] > 0 and ab["overhead_pct"] is not None
    from mavlink_tools.logs import latest_log, load_flight

    log = load_flight(latest_log(logs))
    t_us = log["timestamp"]
    assert (t_us[1:] > t_us[:-1]).all()
    gaps = (t_us[1:] - t_us[:-1]) > 2000  # the windows without logging (and disarmed 5 Hz records)
    assert gaps.sum() >= 2
    assert 0.2 * st["steps"] < len(t_us) < 0.8 * st["steps"]


def test_mass_change_mass_estimate(sitl):
    """scenarios/mass_change.toml: the true mass steps 0.486 -> 0.686 kg at t = 10 s; MASS_EST
    (NAMED_VALUE_FLOAT, simulated time_boot_ms) must be within 3 % of it before t = 20 s."""
    # paced at 4x real time: the ground station's arm / take-off land early in simulated time even
    # on a loaded machine (the mass step at t = 10 s must find the vehicle hovering)
    s = sitl(scenario="scenarios/mass_change.toml", duration=19.5, speed=4.0)
    _arm_and_takeoff(s, 1.0)
    _fly_until_sim_exits(s)
    truth = s.truth()
    hist = s.gcs.named_history.get("MASS_EST", [])
    assert hist, "no MASS_EST received\n" + s.describe()
    before = [v for t, v in hist if 7000 <= t <= 9900]
    after = [v for t, v in hist if 16000 <= t <= 19400]
    assert before and after, hist[-5:]
    m_true = truth["mass"][-1]
    assert m_true == pytest.approx(0.686)
    assert abs(mean(before) - 0.486) / 0.486 < 0.03, mean(before)
    assert all(abs(v - m_true) / m_true < 0.03 for v in after), (min(after), max(after))
    _hover_check(truth, 1.0, 17.0, 19.5, tol=0.1)
    st = _stop_fc(s)
    print(f"mass change: lift-off at t={_liftoff(truth):.2f} s, MASS_EST {mean(after):.4f} kg vs true "
          f"{m_true:.3f}; {st['steps_per_s']:.0f} steps/s (paced 4x)")


def test_quad_x_over_tcp(sitl, tmp_path):
    """The same flight over TCP (sim listens, fc connects) with a quad-X airframe on both sides."""
    scen = tmp_path / "x.toml"
    scen.write_text('duration = 16.0\n[vehicle]\ngeometry = "x"\n')
    af = tmp_path / "quad_x.toml"
    af.write_text('[vehicle]\ngeometry = "x"\n')
    s = sitl(transport="tcp", scenario=scen, airframe=af, duration=16.0)
    _arm_and_takeoff(s, 2.0)
    _fly_until_sim_exits(s)
    truth = s.truth()
    _hover_check(truth, 2.0, 12.0, 16.0)
    tail = [i for i, t in enumerate(truth["t"]) if t >= 12.0]
    assert max(abs(truth["roll"][i]) + abs(truth["pitch"][i]) for i in tail) < 0.05
    assert max(math.hypot(truth["x"][i], truth["y"][i]) for i in tail) < 0.3
    st = _stop_fc(s)
    print(f"quad-X over TCP: {st['steps_per_s']:.0f} steps/s, latency p50 {st['latency_us']['p50']} us "
          f"p99 {st['latency_us']['p99']} us")
    assert st["steps"] == 16 * 500
    assert "connected" in s.sim.out()


def test_realtime_both_sides(sitl):
    """--realtime: sim free-runs on the wall clock, the fc runs its own 500 Hz timer."""
    s = sitl(duration=3.0, sim_args=["--realtime"], fc_args=["--realtime"], speed=0.0)
    t0 = time.monotonic()
    _fly_until_sim_exits(s, timeout=15)
    wall = time.monotonic() - t0
    assert wall >= 2.5  # 3 s of simulated time took about 3 s
    st = _stop_fc(s)
    rt = st["realtime"]
    print(f"realtime: lateness p50 {rt['lateness_us']['p50']} us p99 {rt['lateness_us']['p99']} us, "
          f"missed {rt['missed']} ({rt['missed_pct']:.2f} %), ticks without a new sample {rt['no_sample_ticks']}")
    # a smoke test of the mode, not a benchmark: loose bounds (other jobs may share the CPUs)
    assert st["mode"] == "realtime" and st["steps"] > 750
    assert rt["missed_pct"] < 50.0


# -- CLI errors, help, signals -----------------------------------------------------------------
def _one_line_error(p, code=None):
    rc = p.wait(20)
    err = p.err().strip().splitlines()
    assert rc != 0 and (code is None or rc == code), p.describe()
    assert len(err) == 1, p.describe()
    assert "Traceback" not in p.err()
    return err[0]


def test_bad_scenario_one_line_exit_2(procs, tmp_path, free_udp_port):
    bad = tmp_path / "bad.toml"
    bad.write_text("rate_hz = 500\n[noise]\nacel = 0.1\n")
    p = start_sim(procs, f"udp:127.0.0.1:{free_udp_port}", "--scenario", bad)
    line = _one_line_error(p, 2)
    assert "noise.acel" in line and line.startswith("sim-bridge: error:")
    p2 = start_sim(procs, f"udp:127.0.0.1:{free_udp_port}", "--scenario", tmp_path / "missing.toml")
    assert "not found" in _one_line_error(p2, 2)
    p3 = start_sim(procs, "serial:/dev/ttyS0:57600")
    assert "--listen" in _one_line_error(p3, 2)
    p4 = start_sim(procs, f"udp:127.0.0.1:{free_udp_port}", "--speed", "fast")
    assert "--speed" in _one_line_error(p4, 2)


def test_busy_port_one_line_nonzero(procs):
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    u.bind(("127.0.0.1", 0))
    t = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    t.bind(("127.0.0.1", 0))
    t.listen(1)
    try:
        p = start_sim(procs, f"udp:127.0.0.1:{u.getsockname()[1]}")
        assert "address already in use" in _one_line_error(p)
        p2 = start_sim(procs, f"tcp:127.0.0.1:{t.getsockname()[1]}")
        assert "address already in use" in _one_line_error(p2)
    finally:
        u.close()
        t.close()


def test_fc_bad_arguments_one_line_exit_2(procs, tmp_path):
    sim = f"udp:127.0.0.1:{free_port()}"
    cases = [
        (["--param", "NO_SUCH_PARAM=1"], "NO_SUCH_PARAM"),
        (["--param", "MIS_TAKEOFF_ALT=abc"], "not a number"),
        (["--param", "MIS_TAKEOFF_ALT"], "NAME=VALUE"),
        (["--airframe", str(tmp_path / "none.toml")], "not found"),
        (["--rate", "0"], "--rate"),
        (["--log-ab", "0.1"], "--log-ab needs --log-dir"),
        (["--log-ab", "nan", "--log-dir", str(tmp_path / "ab")], "--log-ab nan"),
        (["--log-ab", "-1", "--log-dir", str(tmp_path / "ab")], "--log-ab -1"),
    ]
    bad_af = tmp_path / "bad_af.toml"
    bad_af.write_text("[vehicle]\nmas = 1.0\n")
    cases.append((["--airframe", str(bad_af)], "vehicle.mas"))
    for args, needle in cases:
        p = start_fc(procs, sim, free_port(), *args)
        line = _one_line_error(p, 2)
        assert needle in line and line.startswith("fc: error:"), (args, line)
    p = procs("fc", "fc.cli", "--sim", sim)  # without --sitl
    assert "--sitl" in _one_line_error(p, 2)
    p = procs("fc", "fc.cli", "--sitl", "--sim", "udp:nowhere")
    assert "--sim" in _one_line_error(p, 2)


def test_help_exits_0(procs):
    for mod in ("fc.cli", "sim_bridge.cli"):
        p = procs(mod, mod, "--help")
        assert p.wait(20) == 0 and "usage:" in p.out() and p.err() == ""


def test_fc_waits_for_simulator_and_stops_cleanly(procs, free_udp_port):
    """No simulator: the fc says so every few seconds and sends HEARTBEATs at 1 Hz, nothing else."""
    sim = RawPeer(1, 51, bind_port=free_udp_port)
    fc = start_fc(procs, f"udp:127.0.0.1:{free_udp_port}", free_port(), "--status-interval", "0")
    try:
        first, _ = sim.wait_for(_is(hil.MSG_HEARTBEAT), 20.0)
        assert first is not None, fc.describe()
        msgs = sim.collect(3.5)
        assert {m.get_msgId() for m in msgs} == {hil.MSG_HEARTBEAT}
        assert 3 <= len(msgs) <= 4  # 1 Hz
        assert "waiting for simulator at udp:127.0.0.1" in fc.out(), fc.describe()
    finally:
        sim.close()
    fc.send_signal(signal.SIGINT)
    assert fc.wait(5) == 0
    _no_traceback(fc)


def test_parameter_set_in_flight_is_logged_and_the_next_flight_log_is_whole(sitl, tmp_path):
    """A PARAM_SET during a logged flight goes into that flight's ULog (as a changed parameter) and
    the next flight's file starts with the new value; both files read back whole. (fc/daemon.py
    once called log_param with its arguments swapped: the change was never logged and the bad
    entry broke every record of the next flight's file.)"""
    from pyulog import ULog

    logs = tmp_path / "logs"
    s = sitl(duration=60.0, speed=4.0, fc_args=["--log-dir", str(logs)])
    c = s.gcs
    _arm_and_takeoff(s, 1.0)
    assert c.recv_match("EXTENDED_SYS_STATE", 10.0, lambda m: m.landed_state == 2) is not None
    c.mav.param_set_send(1, 1, b"MPC_LAND_SPEED", 0.55, 9)
    echo = c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id.rstrip("\x00") == "MPC_LAND_SPEED")
    assert echo is not None and echo.param_value == pytest.approx(0.55)
    ack = c.command_long(MAV_CMD_NAV_LAND, timeout=2.0)
    assert ack is not None and ack.result == 0
    assert c.recv_match("HEARTBEAT", 30.0, lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128), \
        "never disarmed after landing\n" + s.describe()
    _arm_and_takeoff(s, 1.0)  # the second flight
    assert c.recv_match("EXTENDED_SYS_STATE", 10.0, lambda m: m.landed_state == 2) is not None
    c.drain(1.0)
    _stop_fc(s)
    files = sorted(logs.glob("*.ulg"))
    assert len(files) == 2, files
    first, second = (ULog(str(f)) for f in files)
    assert ("MPC_LAND_SPEED", pytest.approx(0.55)) in [(n, v) for _, n, v in first.changed_parameters]
    assert first.initial_parameters["MPC_LAND_SPEED"] == pytest.approx(0.4)
    assert second.initial_parameters["MPC_LAND_SPEED"] == pytest.approx(0.55)
    for u in (first, second):
        d = u.get_dataset("fc_step").data  # (the PX4 topics are there too)
        assert len(d["timestamp"]) > 500 and (d["armed"] > 0).any()


def test_spin_wait_both_sides_flies_the_same(sitl, tmp_path):
    """--spin-us on both sides (off by default): the same lockstep flight as without, step for
    step (one step per sample, none lost, repeated or late), to the same hover; while disarmed the
    ground truth is the same row for row; the spin counters show it ran."""
    runs = {}
    for spin in (0, 50):
        sim_stats = tmp_path / f"sim-stats-{spin}.json"
        extra = ["--spin-us", str(spin)] if spin else []
        s = sitl(duration=14.0, sim_args=["--stats-file", str(sim_stats), *extra], fc_args=extra)
        _arm_and_takeoff(s, 2.0)
        _fly_until_sim_exits(s)
        truth = s.truth()
        m = _hover_check(truth, 2.0, 11.0, 14.0)
        st = _stop_fc(s)
        runs[spin] = (truth, m, st, json.loads(sim_stats.read_text()))
    (t0, m0, st0, sim0), (t1, m1, st1, sim1) = runs[0], runs[50]
    for truth, st, sim in ((t0, st0, sim0), (t1, st1, sim1)):
        assert st["steps"] == sim["steps"] == len(truth["t"]) == 14 * 500
        assert st["duplicates"] == st["stale"] == st["hil"]["resends"] == 0 and not st["faults"]
        assert sim["hil"]["resends"] == sim["hil"]["dups"] == sim["hil"]["late"] == sim["hil"]["stale"] == 0
    assert len(t1["t"]) == len(t0["t"]) and t1["t"] == t0["t"]
    assert abs(m1 - m0) < 0.05
    # before the first arming both flights are the same rows (nothing depends on wall time there)
    lift = min(_liftoff(t0), _liftoff(t1))
    k = next(i for i, t in enumerate(t0["t"]) if t >= lift - 0.5)
    assert k > 100 and all(t0[c][:k] == t1[c][:k] for c in ("x", "y", "z", "roll", "pitch", "yaw", "w1"))
    assert "spin" not in st0 and "spin" not in sim0  # off by default
    assert st1["spin"]["us"] == sim1["spin"]["us"] == 50
    assert st1["spin"]["hits"] + st1["spin"]["misses"] > 0 and sim1["spin"]["hits"] + sim1["spin"]["misses"] > 0
    print(f"spin 50 us: fc {st1['steps_per_s']:.0f} steps/s (without: {st0['steps_per_s']:.0f}), fc spins "
          f"{st1['spin']}, sim spins {sim1['spin']}")


def test_spin_us_bad_arguments_one_line_exit_2(procs):
    """--spin-us out of range, or where it does not apply (real time, TCP, a lossy link): one line,
    exit 2, on both sides."""
    sim = f"udp:127.0.0.1:{free_port()}"
    for args, needle in ((["--spin-us", "-1"], "--spin-us -1: must be 0..10000"),
                         (["--spin-us", "10001"], "--spin-us 10001: must be 0..10000"),
                         (["--spin-us", "50", "--realtime"], "--spin-us is for lockstep over UDP"),
                         (["--spin-us", "x"], "--spin-us")):
        line = _one_line_error(start_fc(procs, sim, free_port(), *args), 2)
        assert needle in line and line.startswith("fc: error:"), (args, line)
    line = _one_line_error(procs("fc", "fc.cli", "--sitl", "--sim", f"tcp:127.0.0.1:{free_port()}",
                                 "--spin-us", "50"), 2)
    assert "--spin-us is for lockstep over UDP" in line, line
    for args, needle in ((["--spin-us", "-1"], "--spin-us"), (["--spin-us", "20000"], "must be 0..10000"),
                         (["--spin-us", "50", "--realtime"], "plain UDP link"),
                         (["--spin-us", "50", "--link-loss", "0.1"], "plain UDP link"),
                         (["--spin-us", "50", "--listen", f"tcp:127.0.0.1:{free_port()}"], "plain UDP link")):
        listen = [] if "--listen" in args else ["--listen", sim]
        line = _one_line_error(procs("sim-bridge", "sim_bridge.cli", *listen, *args), 2)
        assert needle in line and line.startswith("sim-bridge: error:"), (args, line)
