"""Ground-station link: the MAVLink surface of SPEC "Ground-station link".

1. In-process: the real GcsServer + Commander on a kinematic stand-in (tests/gcs_harness.py), driven
   by a pymavlink client over real UDP sockets, stepped in simulated time (fast, deterministic).
2. Processes: `mavtool` exit codes against the stand-in; then the real stack (`sim-bridge` +
   `fc --sitl`) flown by `mavtool mission run`, by MAVSDK (a subprocess under a hard timeout) and by
   a MAVProxy session driven on stdin.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from conftest import free_port  # noqa: E402
from gcs_harness import Harness  # noqa: E402
from pymavlink import mavutil  # noqa: E402

ML = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
HOLD = (4 << 16) | (3 << 24)


class Bench:
    """Harness + pymavlink clients (one per GCS endpoint), stepped together."""

    def __init__(self, n_endpoints: int = 1, **kw):
        self.ports = [free_port() for _ in range(n_endpoints)]
        self.clients = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=255, source_component=190,
                                                   dialect="common") for p in self.ports]
        self.h = Harness([("127.0.0.1", p) for p in self.ports], **kw)
        self.inbox: list[list] = [[] for _ in self.clients]
        self.cursor = [0 for _ in self.clients]  # messages before it have been looked at

    @property
    def mav(self):
        return self.clients[0].mav

    @property
    def c(self):
        return self.h.commander

    def _drain(self):
        for i, cl in enumerate(self.clients):
            while True:
                m = cl.recv_match(blocking=False)
                if m is None:
                    break
                if m.get_type() != "BAD_DATA":
                    self.inbox[i].append(m)

    def run(self, sim_s: float = 0.1, until=None, client: int = 0):
        """Step sim_s of simulated time (or until until(messages) is true); return the messages."""
        start = len(self.inbox[client])
        steps = max(1, int(sim_s * 1e6 / self.h.dt_us))
        for k in range(steps):
            self.h.step()
            self.h.poll(0.0)
            if k % 5 == 0:
                self._drain()
                if until is not None and until(self.inbox[client][start:]):
                    break
        self._drain()
        self.cursor[client] = len(self.inbox[client])
        return self.inbox[client][start:]

    def wait(self, mtype, cond=lambda m: True, sim_s: float = 2.0, client: int = 0):
        """The first message of mtype satisfying cond not looked at yet (stepping up to sim_s)."""
        box = self.inbox[client]
        i = self.cursor[client]
        steps = max(1, int(sim_s * 1e6 / self.h.dt_us))
        k = 0
        while True:
            while i < len(box):
                m = box[i]
                i += 1
                if (mtype is None or m.get_type() == mtype) and cond(m):
                    self.cursor[client] = i
                    return m
            if k >= steps:
                self.cursor[client] = i
                return None
            for _ in range(5):
                self.h.step()
                self.h.poll(0.0)
                k += 1
            self._drain()

    def command(self, cmd, *p, target=(1, 1)):
        q = [float(v) for v in p] + [0.0] * (7 - len(p))
        self.mav.command_long_send(target[0], target[1], cmd, 0, *q)
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, 0.5)

    def close(self):
        self.h.close()
        for cl in self.clients:
            cl.close()


@pytest.fixture
def bench():
    b = Bench()
    b.run(0.5)  # first heartbeat: the clients learn where the vehicle is
    yield b
    b.close()


def names(msgs):
    return [m.get_type() for m in msgs]


# --- identity, streams, health -------------------------------------------------------------------
def test_heartbeat_identity(bench):
    hb = bench.wait("HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == ML.MAV_TYPE_QUADROTOR and hb.autopilot == ML.MAV_AUTOPILOT_PX4
    assert hb.base_mode & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == HOLD and hb.system_status == ML.MAV_STATE_STANDBY
    assert mavutil.mode_string_v10(hb) == "LOITER"  # pymavlink / MAVProxy decode it as PX4


def test_default_stream_rates_in_simulated_time(bench):
    msgs = bench.run(10.0)
    n = {t: names(msgs).count(t) for t in set(names(msgs))}
    expect = {"HEARTBEAT": 10, "ATTITUDE": 300, "LOCAL_POSITION_NED": 300, "GLOBAL_POSITION_INT": 100,
              "ALTITUDE": 100, "EXTENDED_SYS_STATE": 50, "SYS_STATUS": 20, "GPS_RAW_INT": 50,
              "MISSION_CURRENT": 20, "NAMED_VALUE_FLOAT": 100}
    for t, k in expect.items():
        assert abs(n.get(t, 0) - k) <= max(2, k // 50), (t, n.get(t))
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    # time_boot_ms is simulated time
    assert att[-1].time_boot_ms == pytest.approx(bench.h.now_us / 1000, abs=40)
    nv = next(m for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT")
    assert nv.name == "MASS_EST" and nv.value == pytest.approx(bench.h.core.mass_hat, rel=1e-3)


def test_sys_status_health_bits():
    b = Bench(valid_after_s=3.0)
    del b.h.core.healthy["gps"]  # unknown: the GPS bit then follows the position estimate
    try:
        st = b.wait("SYS_STATUS", sim_s=1.0)
        prearm = ML.MAV_SYS_STATUS_PREARM_CHECK
        gps = ML.MAV_SYS_STATUS_SENSOR_GPS
        assert st.onboard_control_sensors_present & prearm
        assert not st.onboard_control_sensors_health & prearm  # not armable yet
        assert not st.onboard_control_sensors_health & gps
        b.run(3.0)
        st = b.wait("SYS_STATUS", sim_s=1.0)
        for bit in (ML.MAV_SYS_STATUS_SENSOR_3D_GYRO, ML.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                    ML.MAV_SYS_STATUS_SENSOR_3D_MAG, ML.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, gps, prearm):
            for field in ("present", "enabled", "health"):
                assert getattr(st, f"onboard_control_sensors_{field}") & bit, (bit, field)
        assert st.onboard_control_sensors_health & ML.MAV_SYS_STATUS_GEOFENCE  # MAVProxy: no "fence breach"
        b.h.core.healthy["mag"] = False
        b.run(1.0)
        st = b.wait("SYS_STATUS", sim_s=1.0)
        assert not st.onboard_control_sensors_health & ML.MAV_SYS_STATUS_SENSOR_3D_MAG
        assert not st.onboard_control_sensors_health & prearm
    finally:
        b.close()


def test_home_position_on_request_and_autopilot_version(bench):
    ack = bench.command(ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    hp = bench.wait("HOME_POSITION", sim_s=0.1)
    assert hp.latitude == 473977420 and hp.longitude == 85455940 and hp.altitude == 488000
    ack = bench.command(ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    av = bench.wait("AUTOPILOT_VERSION", sim_s=0.1)
    for cap in (ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2, ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                ML.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, ML.MAV_PROTOCOL_CAPABILITY_COMMAND_INT):
        assert av.capabilities & cap
    assert bench.command(ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == ML.MAV_RESULT_ACCEPTED
    assert bench.wait("AUTOPILOT_VERSION", sim_s=0.1) is not None
    assert bench.command(ML.MAV_CMD_GET_HOME_POSITION).result == ML.MAV_RESULT_ACCEPTED
    assert bench.command(ML.MAV_CMD_REQUEST_MESSAGE, 9999).result == ML.MAV_RESULT_UNSUPPORTED


def test_set_message_interval(bench):
    assert bench.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE, 200000).result == 0
    msgs = bench.run(5.0)
    assert abs(names(msgs).count("ATTITUDE") - 25) <= 2
    assert bench.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0
    assert "ATTITUDE" not in names(bench.run(2.0))
    assert bench.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE, 0).result == 0
    assert abs(names(bench.run(2.0)).count("ATTITUDE") - 60) <= 3
    assert bench.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, 31000, 1000).result == ML.MAV_RESULT_UNSUPPORTED
    assert bench.command(ML.MAV_CMD_GET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT).result == 0
    mi = bench.wait("MESSAGE_INTERVAL", sim_s=0.1)
    assert (mi.message_id, mi.interval_us) == (ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000)


# --- commands ------------------------------------------------------------------------------------
def test_every_command_is_acked(bench):
    assert bench.command(31337).result == ML.MAV_RESULT_UNSUPPORTED
    assert bench.command(ML.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1).result == ML.MAV_RESULT_UNSUPPORTED
    # REQUEST_DATA_STREAM (MAVProxy) is ignored without harm
    bench.mav.request_data_stream_send(1, 1, 0, 4, 1)
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0).result == ML.MAV_RESULT_ACCEPTED
    assert bench.c.gripper == 1.0
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 1).result == ML.MAV_RESULT_ACCEPTED
    assert bench.c.gripper == -1.0


def test_targets(bench):
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0, target=(0, 0)) is not None
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0, target=(1, 0)) is not None
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0, target=(7, 1)) is None
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0, target=(1, 100)) is None


def test_refusals_are_denied_with_statustext(bench):
    ack = bench.command(ML.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # (a take-off while disarmed is accepted: PX4)
    assert ack.result == ML.MAV_RESULT_DENIED
    st = bench.wait("STATUSTEXT", sim_s=0.2)
    assert st.text == "RTL denied: not flying" and st.severity <= ML.MAV_SEVERITY_CRITICAL
    ack = bench.command(ML.MAV_CMD_DO_SET_MODE, 1, 6, 0)  # OFFBOARD without setpoints
    assert ack.result == ML.MAV_RESULT_DENIED
    assert "setpoint" in bench.wait("STATUSTEXT", sim_s=0.2).text
    ack = bench.command(ML.MAV_CMD_DO_SET_MODE, 1, 5, 0)  # ACRO (POSCTL and ALTCTL are modes since issue 12)
    assert ack.result == ML.MAV_RESULT_DENIED
    assert "ACRO not supported" in bench.wait("STATUSTEXT", sim_s=0.2).text
    ack = bench.command(ML.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == ML.MAV_RESULT_DENIED


def test_arm_takeoff_mode_land_flow(bench):
    # MAVSDK's arm: p2 NaN; the heartbeat shows it at once, not at the next 1 Hz slot
    t0 = bench.h.now_us
    assert bench.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1, math.nan).result == 0
    hb = bench.wait("HEARTBEAT", lambda m: m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED, 0.5)
    assert hb is not None and (bench.h.now_us - t0) < 100_000
    assert hb.system_status == ML.MAV_STATE_ACTIVE
    assert bench.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0).result == 0  # a repeat (MAVProxy p2 0)
    # MAVSDK's takeoff: MIS_TAKEOFF_ALT first, then p7 NaN
    bench.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.7, ML.MAV_PARAM_TYPE_REAL32)
    pv = bench.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", 0.3)
    assert pv.param_value == pytest.approx(1.7) and pv.param_type == ML.MAV_PARAM_TYPE_REAL32
    assert bench.command(ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    es = bench.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == ML.MAV_LANDED_STATE_TAKEOFF, 1.0)
    assert es is not None
    hb = bench.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, 10.0)
    assert hb is not None
    gp = bench.wait("GLOBAL_POSITION_INT", sim_s=0.5)
    assert gp.relative_alt / 1000 == pytest.approx(1.7, abs=0.25)
    # pymavlink's set_mode: p1 without the armed bit is not a disarm
    assert bench.command(ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6).result == 0
    hb = bench.wait("HEARTBEAT", lambda m: m.custom_mode == (4 << 16) | (6 << 24), 0.5)
    assert hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED
    assert bench.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == ML.MAV_LANDED_STATE_LANDING, 1.0)
    hb = bench.wait("HEARTBEAT", lambda m: not m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED, 20.0)
    assert hb is not None
    texts = [m.text for m in bench.inbox[0] if m.get_type() == "STATUSTEXT"]
    assert "Landing detected" in texts and "Disarmed: landed" in texts


def test_set_mode_message(bench):
    # SET_MODE (11), as older QGroundControl sends it: PX4 custom_mode
    bench.mav.set_mode_send(1, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (6 << 24))
    hb = bench.wait("HEARTBEAT", lambda m: m.custom_mode == (4 << 16) | (6 << 24), 0.5)
    assert hb is not None and not hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED


def test_reposition_command_int(bench):
    c = bench.c
    bench.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    bench.command(ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.0)
    bench.run(5.0)
    f = c.frame
    lat, lon, _ = f.to_global(3.0, 1.0, 0.0)
    # MAVSDK goto_location: COMMAND_INT, frame 0 (AMSL), p4 yaw rad
    bench.mav.command_int_send(1, 1, 0, ML.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0.0,
                               int(round(lat * 1e7)), int(round(lon * 1e7)), f.alt0 + 2.0)
    ack = bench.wait("COMMAND_ACK", lambda m: m.command == ML.MAV_CMD_DO_REPOSITION, 0.3)
    assert ack.result == 0
    bench.run(8.0)
    e = bench.h.core.est
    assert (e.x, e.y, -e.z) == pytest.approx((3.0, 1.0, 2.0), abs=0.1)
    # relative-altitude frame 6
    bench.mav.command_int_send(1, 1, 6, ML.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
                               int(round(lat * 1e7)), int(round(lon * 1e7)), 1.0)
    assert bench.wait("COMMAND_ACK", lambda m: m.command == ML.MAV_CMD_DO_REPOSITION, 0.3).result == 0
    bench.run(4.0)
    assert -e.z == pytest.approx(1.0, abs=0.1)


def test_offboard_over_mavlink(bench):
    bench.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    bench.command(ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.0)
    bench.run(4.0)

    def sp(x, y, z):
        bench.mav.set_position_target_local_ned_send(0, 1, 1, ML.MAV_FRAME_LOCAL_NED, 2552, x, y, z,
                                                     0, 0, 0, 0, 0, 0, 0.0, 0)
    sp(1.0, -1.0, -1.2)
    bench.run(0.05)
    assert bench.command(ML.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == 0
    for _ in range(60):
        sp(1.0, -1.0, -1.2)
        bench.run(0.05)
    e = bench.h.core.est
    assert (e.x, e.y, e.z) == pytest.approx((1.0, -1.0, -1.2), abs=0.05)
    hb = bench.wait("HEARTBEAT", lambda m: m.custom_mode == 6 << 16, 1.5)
    assert hb is not None
    hb = bench.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, 1.5)  # setpoints stopped
    assert hb is not None


# --- parameters ----------------------------------------------------------------------------------
def test_param_list_read_set(bench):
    store = bench.h.store
    bench.mav.param_request_list_send(1, 1)
    msgs = bench.run(0.3, lambda ms: names(ms).count("PARAM_VALUE") >= len(store))
    pv = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert len(pv) == len(store)
    assert sorted(m.param_index for m in pv) == list(range(len(store)))
    wire = {"FLOAT": ML.MAV_PARAM_TYPE_REAL32, "INT32": ML.MAV_PARAM_TYPE_INT32}
    assert all(m.param_count == len(store) and m.param_type == wire[store.definition(m.param_id).type] for m in pv)
    assert any(m.param_type == ML.MAV_PARAM_TYPE_INT32 for m in pv)  # PX4's INT32 ones (NAV_DLL_ACT, ...)
    assert {m.param_id for m in pv} == set(store.names())
    bench.mav.param_request_read_send(1, 1, b"", 3)
    m = bench.wait("PARAM_VALUE", sim_s=0.2)
    assert m.param_index == 3 and m.param_id == store.name_at(3)
    bench.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    err = bench.wait("PARAM_ERROR", sim_s=0.2)
    assert err.param_id == "NO_SUCH_PARAM" and err.error == ML.MAV_PARAM_ERROR_DOES_NOT_EXIST
    bench.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)
    assert bench.wait("PARAM_ERROR", sim_s=0.2) is not None


@pytest.mark.parametrize("value", [99.0, math.nan])
def test_param_set_out_of_range(bench, value):
    old = bench.h.store.get("MPC_LAND_SPEED")
    bench.mav.param_set_send(1, 1, b"MPC_LAND_SPEED", value, 9)
    msgs = bench.run(0.2, lambda ms: "STATUSTEXT" in names(ms))
    err = next(m for m in msgs if m.get_type() == "PARAM_ERROR")
    assert err.error == ML.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    pv = next(m for m in msgs if m.get_type() == "PARAM_VALUE")
    assert pv.param_id == "MPC_LAND_SPEED" and pv.param_value == pytest.approx(old)
    st = next(m for m in msgs if m.get_type() == "STATUSTEXT")
    assert "MPC_LAND_SPEED" in st.text
    assert bench.h.store.get("MPC_LAND_SPEED") == old


def test_param_change_is_broadcast_to_every_gcs():
    b = Bench(n_endpoints=2)
    try:
        b.run(0.5)
        b.clients[1].mav.param_set_send(1, 1, b"NAV_ACC_RAD", 0.5, 9)
        m0 = b.wait("PARAM_VALUE", lambda m: m.param_id == "NAV_ACC_RAD", 0.3, client=0)
        m1 = b.wait("PARAM_VALUE", lambda m: m.param_id == "NAV_ACC_RAD", 0.3, client=1)
        assert m0.param_value == pytest.approx(0.5) and m1.param_value == pytest.approx(0.5)
    finally:
        b.close()


# --- missions ------------------------------------------------------------------------------------
def _wp(seq, n, e, alt, cmd=16, frame=6, p1=0.0, p2=0.0):
    from fc.geometry import LocalFrame

    lat, lon, _ = LocalFrame(47.397742, 8.545594, 488.0).to_global(n, e, 0)
    return dict(seq=seq, frame=frame, command=cmd, current=0, autocontinue=1, param1=p1, param2=p2, param3=0.0,
                param4=math.nan, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt)


def _upload(bench, items, legacy=False, mtype=0):
    bench.mav.mission_count_send(1, 1, len(items), mtype)
    while True:
        m = bench.wait(None, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 0.3)
        if m is None or m.get_type() == "MISSION_ACK":
            return m
        assert m.mission_type == mtype
        it = dict(items[m.seq], seq=m.seq)
        if legacy:
            it["x"], it["y"] = it["x"] * 1e-7, it["y"] * 1e-7
            bench.mav.mission_item_send(1, 1, **it, mission_type=mtype)
        else:
            bench.mav.mission_item_int_send(1, 1, **it, mission_type=mtype)


def _download(bench, legacy=False, mtype=0):
    bench.mav.mission_request_list_send(1, 1, mtype)
    count = bench.wait("MISSION_COUNT", lambda m: m.mission_type == mtype, 0.3).count
    out = []
    for s in range(count):
        if legacy:
            bench.mav.mission_request_send(1, 1, s, mtype)
            out.append(bench.wait("MISSION_ITEM", lambda m, s=s: m.seq == s, 0.3))
        else:
            bench.mav.mission_request_int_send(1, 1, s, mtype)
            out.append(bench.wait("MISSION_ITEM_INT", lambda m, s=s: m.seq == s, 0.3))
    bench.mav.mission_ack_send(1, 1, 0, mtype)
    return out


MISSION = [_wp(0, 0, 0, 1.0, cmd=22), _wp(1, 2, 0, 1.0), dict(_wp(2, 0, 0, 0, cmd=211, frame=2), x=0, y=0,
                                                             param1=1, param2=0), _wp(3, 2, 2, 1.0, cmd=19, p1=1.0),
           _wp(4, 0, 0, 0.0, cmd=21)]


def test_mission_upload_download_roundtrip(bench):
    ack = _upload(bench, MISSION)
    assert ack.type == ML.MAV_MISSION_ACCEPTED
    assert len(bench.c.mission) == 5
    down = _download(bench)
    for a, m in zip(MISSION, down):
        assert (m.seq, m.frame, m.command, m.x, m.y) == (a["seq"], a["frame"], a["command"], a["x"], a["y"])
        assert m.z == pytest.approx(a["z"]) and m.param1 == pytest.approx(a["param1"])
    assert down[0].current == 1
    legacy = _download(bench, legacy=True)
    assert legacy[1].x == pytest.approx(MISSION[1]["x"] * 1e-7, abs=1e-5)  # float32 degrees
    # MISSION_CURRENT right after the upload and in the stream
    mc = bench.wait("MISSION_CURRENT", sim_s=1.0)
    assert mc.seq == 0 and mc.total == 5


def test_mission_legacy_upload_and_flight(bench):
    assert _upload(bench, MISSION, legacy=True).type == ML.MAV_MISSION_ACCEPTED
    bench.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert bench.command(ML.MAV_CMD_MISSION_START, 0, 0).result == 0  # pymavlink's set_mode_auto
    msgs = bench.run(60.0, lambda ms: any(m.get_type() == "HEARTBEAT" and not m.base_mode & 128 for m in ms))
    reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2, 3, 4]
    assert bench.c.gripper == 1.0
    cur = [m for m in msgs if m.get_type() == "MISSION_CURRENT"]
    assert {m.seq for m in cur} >= {0, 1, 3, 4}
    assert cur[-1].mission_state == ML.MISSION_STATE_COMPLETE


def test_mission_bad_item_is_refused_and_old_kept(bench):
    assert _upload(bench, MISSION).type == 0
    bad = [MISSION[0], dict(MISSION[1], command=31337)]
    ack = _upload(bench, bad)
    assert ack.type == ML.MAV_MISSION_UNSUPPORTED
    assert "31337" in bench.wait("STATUSTEXT", sim_s=0.2).text
    assert len(bench.c.mission) == 5
    ack = _upload(bench, [dict(MISSION[1], z=math.nan)])
    assert ack.type == ML.MAV_MISSION_INVALID_PARAM7
    ack = _upload(bench, [dict(MISSION[1], frame=1)])
    assert ack.type == ML.MAV_MISSION_UNSUPPORTED_FRAME


def test_mission_clear_set_current_fence_rally(bench):
    assert _upload(bench, MISSION).type == 0
    bench.mav.mission_set_current_send(1, 1, 3)
    assert bench.wait("MISSION_CURRENT", lambda m: m.seq == 3, 0.2) is not None
    assert bench.command(ML.MAV_CMD_DO_SET_MISSION_CURRENT, 1).result == 0
    assert bench.c.mission.current == 1
    assert bench.command(ML.MAV_CMD_DO_SET_MISSION_CURRENT, 9).result == ML.MAV_RESULT_DENIED
    bench.mav.mission_clear_all_send(1, 1, 0)
    assert bench.wait("MISSION_ACK", sim_s=0.2).type == 0
    assert len(bench.c.mission) == 0
    # geofence / rally: empty ones (QGC uploads them with every plan) clear them
    bench.mav.mission_count_send(1, 1, 0, ML.MAV_MISSION_TYPE_FENCE)
    assert bench.wait("MISSION_ACK", sim_s=0.2).type == 0
    bench.mav.mission_request_list_send(1, 1, ML.MAV_MISSION_TYPE_FENCE)
    assert bench.wait("MISSION_COUNT", sim_s=0.2).count == 0


def test_mission_upload_retries_then_gives_up(bench, monkeypatch):
    import fc.links.gcs.mission as G

    monkeypatch.setattr(G, "UPLOAD_RETRY_S", 0.05)
    monkeypatch.setattr(G, "UPLOAD_RETRIES", 3)
    bench.mav.mission_count_send(1, 1, 2, 0)
    reqs, ack = [], None
    end = time.monotonic() + 2.0
    while time.monotonic() < end and ack is None:
        for m in bench.run(0.02):
            if m.get_type() == "MISSION_REQUEST_INT":
                reqs.append(m.seq)
            elif m.get_type() == "MISSION_ACK":
                ack = m
        time.sleep(0.01)
    assert reqs == [0, 0, 0, 0]  # the request and three retries
    assert ack is not None and ack.type == ML.MAV_MISSION_OPERATION_CANCELLED


# --- robustness, several ground stations ---------------------------------------------------------
def test_garbage_is_counted_not_raised(bench):
    port = bench.h.gcs.ports[0]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for k in range(50):
            s.sendto(bytes([0xFD, 9, 0, 0, k, 1, 1, 0, 0, 0]) + os.urandom(k), ("127.0.0.1", port))
        s.sendto(os.urandom(2000), ("127.0.0.1", port))
    bench.run(0.2)
    assert bench.h.gcs.stats["rx_errors"] > 0
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0).result == 0  # still answering


def test_several_ground_stations_and_an_extra_peer():
    b = Bench(n_endpoints=2)
    try:
        msgs0 = b.run(2.0, client=0)
        msgs1 = b.inbox[1]
        assert names(msgs0).count("HEARTBEAT") >= 2 and names(msgs1).count("HEARTBEAT") >= 2
        assert len(set(b.h.gcs.ports)) == 2
        # a third client talks to the first socket (e.g. a script that learnt its port): answered there
        third = mavutil.mavlink_connection(f"udpout:127.0.0.1:{b.h.gcs.ports[0]}", source_system=254,
                                           source_component=190, dialect="common")
        third.mav.command_long_send(1, 1, ML.MAV_CMD_DO_GRIPPER, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = None
        for _ in range(50):
            b.run(0.02)
            ack = third.recv_match(type="COMMAND_ACK", blocking=False)
            if ack is not None:
                break
        assert ack is not None and ack.result == 0 and ack.target_system == 254
        b.run(1.5)
        got = []
        while (m := third.recv_match(blocking=False)) is not None:
            got.append(m.get_type())
        assert "HEARTBEAT" in got  # and it now gets the streams too
        assert not any(m.get_type() == "COMMAND_ACK" for m in b.inbox[1])  # the ack went to its asker only
        third.close()
    finally:
        b.close()


def test_long_statustext_is_chunked(bench):
    bench.c.event(6, "x" * 120)
    msgs = [m for m in bench.run(0.05) if m.get_type() == "STATUSTEXT"]
    assert len(msgs) == 3 and {m.id for m in msgs} == {msgs[0].id} and msgs[0].id != 0
    assert [m.chunk_seq for m in msgs] == [0, 1, 2]
    assert "".join(m.text for m in msgs) == "x" * 120


# --- mavtool against the stand-in ---------------------------------------------------------------
@pytest.fixture
def standin(tmp_path):
    port = free_port()
    log = open(tmp_path / "harness.log", "wb")
    p = subprocess.Popen([PY, str(ROOT / "tests" / "gcs_harness.py"), "--gcs", f"127.0.0.1:{port}",
                          "--speed", "4", "--duration", "600", "--payload", "0.15"],
                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    yield port
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(5)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)
    log.close()


def mavtool(*args, timeout=60):
    r = subprocess.run([PY, "-m", "mavlink_tools.cli", *args], capture_output=True, text=True, timeout=timeout,
                       cwd=ROOT)
    return r.returncode, r.stdout, r.stderr


def test_mavtool_exit_codes(standin, tmp_path):
    url = f"udpin:127.0.0.1:{standin}"
    rc, out, err = mavtool("--url", url, "mission", "run", str(tmp_path / "none.plan"))
    assert rc == 2 and "no such file" in err and "Traceback" not in err
    rc, out, err = mavtool("mission")
    assert rc == 2 and len(err.strip().splitlines()) == 1
    rc, out, err = mavtool("--url", f"udpin:127.0.0.1:{free_port()}", "--timeout", "1", "arm")
    assert rc == 3 and "no vehicle" in err
    tlog = tmp_path / "t.tlog"
    rc, out, err = mavtool("--url", url, "--tlog", str(tlog), "land")
    assert rc == 1 and "Land denied: disarmed" in err
    rc, out, err = mavtool("--url", url, "param", "set", "MPC_LAND_SPEED", "99")
    assert rc == 1 and "outside" in err
    rc, out, err = mavtool("--url", url, "param", "get", "NO_SUCH_PARAM")
    assert rc == 1 and "does not exist" in err
    rc, out, err = mavtool("--url", url, "param", "set", "MPC_LAND_SPEED", "0.5")
    assert rc == 0 and out.strip() == "MPC_LAND_SPEED 0.5"
    rc, out, err = mavtool("--url", url, "param", "list")
    assert rc == 0 and "MIS_TAKEOFF_ALT" in out and len(out.splitlines()) >= 15
    rc, out, err = mavtool("--url", url, "mode", "OFFBOARD")  # refused: no setpoints
    assert rc == 1
    rc, out, err = mavtool("--url", url, "watch", "--count", "2", "--interval", "0.2")
    assert rc == 0 and len(out.splitlines()) == 2 and "HOLD" in out and "MASS_EST" in out
    # the tlog is a MAVProxy telemetry log pymavlink can read back
    mlog = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (m := mlog.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "COMMAND_ACK", "STATUSTEXT"} <= types


def test_mavtool_arm_takeoff_land(standin):
    url = f"udpin:127.0.0.1:{standin}"
    assert mavtool("--url", url, "arm")[0] == 0
    rc, out, err = mavtool("--url", url, "takeoff", "1.2", "--wait")
    assert rc == 0 and "holding at 1.2" in out
    rc, out, err = mavtool("--url", url, "mission", "upload", str(ROOT / "missions" / "square.waypoints"))
    assert rc == 0
    rc, out, err = mavtool("--url", url, "mission", "download")
    assert rc == 0 and len(out.splitlines()) == 6 and "LAND" in out
    assert mavtool("--url", url, "land", "--wait")[0] == 0


# --- the real stack ------------------------------------------------------------------------------
def _stack(sitl, speed, duration=200.0):
    port = free_port()
    s = sitl(scenario=ROOT / "missions" / "payload_scenario.toml", speed=speed, duration=duration,
             fc_args=("--gcs", f"udp:127.0.0.1:{port}"))
    return s, port


def test_sitl_mavtool_payload_mission(sitl, tmp_path):
    s, port = _stack(sitl, speed=0)
    rc, out, err = mavtool("--url", f"udpin:127.0.0.1:{port}", "--timeout", "20", "--tlog", str(tmp_path / "m.tlog"),
                           "mission", "run", str(ROOT / "missions" / "payload_drop.plan"), timeout=150)
    print(out, err)
    assert rc == 0, out + err + s.describe()
    assert "6 of 6 checks passed" in out
    # the fixture's own GCS socket was served at the same time (several ground stations)
    assert s.gcs.recv_match("HEARTBEAT", timeout=5) is not None


def test_sitl_mavsdk(sitl, tmp_path):
    s, port = _stack(sitl, speed=2)
    try:
        r = subprocess.run([PY, "-m", "mavlink_tools.mavsdk_check", "--url", f"udpin://127.0.0.1:{port}",
                            "--mass-kg", "0.486", "--plan", str(ROOT / "missions" / "payload_rtl.plan")],
                           capture_output=True, text=True, timeout=150, cwd=ROOT, start_new_session=True)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"MAVSDK run exceeded its hard timeout\n{exc.stdout}\n{s.describe()}")
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("ok ", "FAIL ", "SUMMARY "))]
    print("\n".join(lines))
    assert r.returncode == 0, "\n".join(lines) + r.stderr[-3000:] + s.describe()
    summary = json.loads(next(ln for ln in lines if ln.startswith("SUMMARY "))[8:])
    assert summary["mission_progress"][0] == summary["mission_progress"][1] == 7
    assert abs(summary["mass_after_drop"] - 0.486) / 0.486 < 0.05


def test_sitl_mavproxy_stdin_session(sitl, tmp_path):
    s, port = _stack(sitl, speed=2)
    mavproxy = Path(PY).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.skip("MAVProxy not installed")
    out_path = tmp_path / "mavproxy.out"
    out = open(out_path, "wb")
    p = subprocess.Popen([PY, str(mavproxy), f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={tmp_path}"],
                         stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
                         start_new_session=True)

    def wait_for(text, timeout=20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in out_path.read_text(errors="replace"):
                return True
            time.sleep(0.1)
        return False

    def send(line):
        p.stdin.write((line + "\n").encode())
        p.stdin.flush()

    try:
        assert wait_for("online system 1"), out_path.read_text()
        assert wait_for(f"Received {len(_param_names())} parameters", 30), out_path.read_text()
        send("param show MIS_TAKEOFF_ALT")
        assert wait_for("MIS_TAKEOFF_ALT  1.0"), out_path.read_text()
        # an INT32 parameter (PX4's bytewise encoding) set and read back by MAVProxy
        send("param set GF_ACTION 1")  # (queued by MAVProxy: show until the new value is back)
        for _ in range(20):
            send("param show GF_ACTION")
            if wait_for("GF_ACTION        1", 0.5):
                break
        assert wait_for("GF_ACTION        1", 0.1), out_path.read_text()
        send("param set GF_ACTION 2")
        send("arm throttle")
        assert wait_for("COMPONENT_ARM_DISARM: ACCEPTED"), out_path.read_text()
        assert wait_for("ARMED")
        send("takeoff 1.5")
        assert wait_for("NAV_TAKEOFF: ACCEPTED"), out_path.read_text()
        assert wait_for("Takeoff complete", 30), out_path.read_text()
        send("long DO_SET_MODE 1 4 6")  # MAVProxy's `mode LAND` is broken for PX4: GCS-NOTES
        assert wait_for("Mode LAND"), out_path.read_text()
        assert wait_for("Disarmed: landed", 40), out_path.read_text()
        text = out_path.read_text()
        assert "fence breach" not in text.lower()
    finally:
        try:
            p.stdin.close()
        except OSError:
            pass
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
        out.close()


def _param_names():
    from fc.registry import default_store

    return default_store().names()


def test_unknown_gps_accuracy_and_a_nonfinite_heading_do_not_stop_the_streams(bench):
    """HIL_GPS eph/epv 65535 (unknown) reach the fc as NaN; a non-finite yaw estimate can happen on
    a bad run. GPS_RAW_INT then says 'unknown' (65535) and VFR_HUD / GLOBAL_POSITION_INT a heading
    of 0, and every other stream of the same tick still goes out on time (the builders once raised
    on int(NaN) and took the rest of the tick with them)."""
    g = bench.h.core.gps
    g.eph_m = g.epv_m = math.nan
    g.vn = math.nan  # no course over ground either
    bench.h.core.est.yaw = math.inf
    msgs = bench.run(1.0)
    gps = [m for m in msgs if m.get_type() == "GPS_RAW_INT"]
    hud = [m for m in msgs if m.get_type() == "VFR_HUD"]
    assert len(gps) >= 4 and len(hud) >= 3
    assert all(m.eph == 65535 and m.epv == 65535 and m.cog == 65535 for m in gps)
    assert all(m.heading == 0 for m in hud)
    assert sum(m.get_type() == "ATTITUDE" for m in msgs) >= 25  # 30 Hz, none lost
    assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs) >= 25
    assert bench.h.gcs.stats["tx_errors"] == 0


def test_heartbeat_mode_flags_as_px4():
    """HEARTBEAT base_mode as PX4's HEARTBEAT stream: custom mode and stabilized always, auto +
    guided in AUTO modes, guided in OFFBOARD, manual input in POSCTL / ALTCTL, armed when armed."""
    from gcs_harness import Harness
    from pymavlink.dialects.v20 import common as ML

    h = Harness([("127.0.0.1", free_port())])
    try:
        link = h.gcs.links[0]

        def flags():
            raw = h.gcs.streams.heartbeat(link).pack(link.enc)
            return link.enc.parse_char(raw).base_mode

        h.run_for(0.5)
        f_hold = flags()
        assert f_hold & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and f_hold & ML.MAV_MODE_FLAG_STABILIZE_ENABLED
        assert f_hold & ML.MAV_MODE_FLAG_AUTO_ENABLED  # HOLD is AUTO.LOITER in PX4
        assert not f_hold & (ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | ML.MAV_MODE_FLAG_SAFETY_ARMED)
        assert h.commander.set_mode_name("POSCTL")[0] == ML.MAV_RESULT_ACCEPTED
        f = flags()
        assert f & ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED and not f & ML.MAV_MODE_FLAG_AUTO_ENABLED
        assert h.commander.set_mode_name("ALTCTL")[0] == ML.MAV_RESULT_ACCEPTED
        assert flags() & ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    finally:
        h.close()


def test_streams_are_framed_byte_for_byte_as_pymavlink_frames_them():
    """fc/links/mavframe.py frames every streamed message (and any other pymavlink message) as
    pymavlink's own pack does: the same bytes for the same sequence number, on an unsigned link;
    a signing link goes through pymavlink (the signature)."""
    import random

    from pymavlink.dialects.v20 import common as ML2

    from fc.links import mavframe
    from fc.param_metadata import MAVLink_component_metadata_message

    b = Bench(valid_after_s=0.5)
    try:
        b.run(2.0)  # a converged estimate, home, a GPS fix: every builder has something to say
        link = b.h.gcs.links[0]
        enc = link.enc
        built = 0
        for builder in b.h.gcs.streams.builders.values():
            msg = builder(link)
            if msg is None:
                continue
            for seq in (0, 77, 255):
                enc.seq = seq
                fast = mavframe.pack(msg, enc)
                del msg._pack  # pymavlink's own framing again
                assert fast == msg.pack(enc), (msg.get_type(), seq)
                assert enc.seq == seq  # used, not advanced (as pymavlink's pack)
            built += 1
        assert built >= 12, built
        # trailing zeros trimmed to one byte, as pymavlink does; a custom message (COMPONENT_METADATA)
        rng = random.Random(7)
        for msg in (enc.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                    enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                    enc.statustext_encode(6, b"x" * 50, 0, 0),
                    enc.local_position_ned_encode(rng.getrandbits(32), *(rng.uniform(-1e3, 1e3) for _ in range(6))),
                    MAVLink_component_metadata_message(123, 0xDEADBEEF, "mftp://[;comp=1]/x.json")):
            fast = mavframe.pack(msg, enc)
            del msg._pack
            assert fast == msg.pack(enc), msg.get_type()
        # signed: pymavlink's path, the signature included
        sig = ML2.MAVLink(None, 1, 1)
        sig.signing.secret_key = bytes(range(32))
        sig.signing.link_id = 1
        sig.signing.sign_outgoing = True
        sig.signing.timestamp = 1_000_000
        m = sig.heartbeat_encode(2, 12, 0, 0, 0, 3)
        frame = mavframe.pack(m, sig)
        assert frame[2] & ML2.MAVLINK_IFLAG_SIGNED and len(frame) == 12 + len(m._payload) + 13
    finally:
        b.close()
