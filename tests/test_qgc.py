"""QGroundControl's own flows, replayed over pymavlink against the real SITL (sim-bridge + fc --sitl),
message for message as QGC's PX4 firmware plugin sends them (src/FirmwarePlugin/PX4/
PX4FirmwarePlugin.cc, InitialConnectStateMachine, ParameterManager), judged by the simulator's
ground truth: the initial connect (nothing QGC would flag), Takeoff (NAV_TAKEOFF while disarmed,
p7 = ALTITUDE.altitude_amsl + slider, arm after the ACK), change altitude and go to location
(DO_REPOSITION, COMMAND_LONG and COMMAND_INT), Return (SET_MODE AUTO.RTL), and a plan with
takeoff / waypoints / gripper / RTL started as QGC's Start Mission does (SET_MODE AUTO.MISSION while
disarmed, then arm)."""
from __future__ import annotations

import math
import signal
import struct
import time

import pytest
from conftest import mean

from fc.geometry import LocalFrame

pytestmark = pytest.mark.timeout(180)

MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_REPOSITION = 192
CHANGE_MODE = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
HOLD = (4 << 16) | (3 << 24)
RTL = (4 << 16) | (5 << 24)
MISSION = (4 << 16) | (4 << 24)
# parameters QGC's PX4 pages read without checking they exist (a missing one pops "Parameters are
# missing from firmware"), and PX4's own list of those QGC cannot do without
QGC_PARAMS = ("MAV_SYS_ID", "SYS_AUTOSTART", "CAL_MAG0_ID", "CAL_MAG1_ID", "CAL_MAG2_ID", "CAL_GYRO0_ID",
              "CAL_ACC0_ID", "RTL_RETURN_ALT", "RTL_DESCEND_ALT", "RTL_LAND_DELAY", "COM_RC_LOSS_T",
              "COM_LOW_BAT_ACT", "NAV_RCL_ACT", "NAV_DLL_ACT", "BAT1_SOURCE", "RC_MAP_MODE_SW", "COM_FLTMODE1",
              "COM_FLTMODE6", "RC_MAP_POSCTL_SW", "RC_MAP_LOITER_SW", "RC_MAP_RETURN_SW", "RC_MAP_ROLL",
              "RC_MAP_PITCH", "RC_MAP_YAW", "RC_MAP_THROTTLE", "RC_MAP_FLAPS", "RC_MAP_AUX1", "RC_MAP_AUX2",
              "COM_RC_IN_MODE", "BAT_CRIT_THR", "BAT_EMERGEN_THR", "BAT_LOW_THR", "CAL_MAG3_ID", "CAL_MAG0_ROT",
              "SENS_BOARD_ROT", "SENS_BOARD_X_OFF", "SENS_DPRES_OFF", "TRIG_MODE", "UAVCAN_ENABLE",
              "SYS_PARAM_VER", "PD_GRIPPER_EN", "MIS_TAKEOFF_ALT", "GF_ACTION")
INT32_PARAMS = ("MAV_SYS_ID", "SYS_AUTOSTART", "PD_GRIPPER_EN", "NAV_DLL_ACT", "GF_ACTION", "COM_RC_IN_MODE")


def int32(pv) -> int:
    return struct.unpack("<i", struct.pack("<f", pv.param_value))[0]


def set_mode(c, custom_mode: int) -> None:
    """QGC's mode change for PX4: the SET_MODE message (not DO_SET_MODE)."""
    c.mav.set_mode_send(1, 1, custom_mode)  # base_mode: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def ack_of(c, command: int, timeout: float = 3.0):
    return c.recv_match("COMMAND_ACK", timeout, lambda m: m.command == command)


def wait_mode(c, custom_mode: int, timeout: float = 30.0, armed: bool | None = None):
    return c.recv_match("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1 and m.custom_mode == custom_mode
                        and (armed is None or bool(m.base_mode & 128) == armed))


def altitude_amsl(c, timeout: float = 5.0) -> float:
    """QGC's vehicle altitudeAMSL: ALTITUDE.altitude_amsl once ALTITUDE has been seen."""
    m = c.recv_match("ALTITUDE", timeout)
    assert m is not None
    return m.altitude_amsl


def home_position(c):
    c.mav.command_long_send(1, 1, MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    h = c.recv_match("HOME_POSITION", 3.0)
    assert h is not None
    return h


def truth_at(truth: dict, t_s: float) -> dict:
    i = min(range(len(truth["t"])), key=lambda k: abs(truth["t"][k] - t_s))
    return {k: v[i] for k, v in truth.items()}


def stop_and_truth(s) -> dict:
    s.sim.stop(signal.SIGTERM)
    return s.truth()


def test_qgc_initial_connect_has_nothing_qgc_would_flag(sitl):
    s = sitl(duration=0.0)  # runs until stopped
    c = s.gcs
    c.mav.command_long_send(1, 1, MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)  # AUTOPILOT_VERSION
    assert ack_of(c, MAV_CMD_REQUEST_MESSAGE).result == 0
    av = c.recv_match("AUTOPILOT_VERSION", 3.0)
    assert av is not None
    major, minor, patch = (av.flight_sw_version >> 24) & 0xFF, (av.flight_sw_version >> 16) & 0xFF, \
        (av.flight_sw_version >> 8) & 0xFF
    assert (major, minor, patch) >= (1, 4, 1)  # QGC: "supports PX4 Pro firmware Version 1.4.1 and above"
    assert av.capabilities & 16384 and av.capabilities & 32768  # MISSION_FENCE, MISSION_RALLY: QGC loads them
    # the full parameter download, gaps re-requested by index (QGC's ParameterManager)
    c.mav.param_request_list_send(1, 1)
    got: dict[str, object] = {}
    count = None
    end = time.monotonic() + 20
    quiet = time.monotonic() + 3.0
    while time.monotonic() < end:
        m = c.recv_match("PARAM_VALUE", 0.3)
        if m is not None:
            got[m.param_id] = m
            count = m.param_count
            quiet = time.monotonic() + 3.0
        if count is not None and len(got) >= count:
            break
        if time.monotonic() > quiet and count is not None:
            have = {p.param_index for p in got.values()}
            for i in [k for k in range(count) if k not in have][:10]:
                c.mav.param_request_read_send(1, 1, b"", i)
            quiet = time.monotonic() + 1.0
    assert count is not None and len(got) == count
    missing = [p for p in QGC_PARAMS if p not in got]
    assert missing == []
    for name in INT32_PARAMS:
        assert got[name].param_type == 6, name  # MAV_PARAM_TYPE_INT32, PX4's bytewise encoding
    assert int32(got["SYS_AUTOSTART"]) == 5001  # quad-+ (Table I's geometry)
    assert int32(got["PD_GRIPPER_EN"]) == 1  # QGC shows the gripper buttons
    assert int32(got["MAV_SYS_ID"]) == 1
    assert got["MIS_TAKEOFF_ALT"].param_type == 9
    # mission, fence and rally lists
    for mtype in (0, 1, 2):
        c.mav.mission_request_list_send(1, 1, mtype)
        mc = c.recv_match("MISSION_COUNT", 3.0, lambda m, t=mtype: m.mission_type == t)
        assert mc is not None and mc.count == 0
        c.mav.mission_ack_send(1, 1, 0, mtype)
    assert home_position(c).altitude == pytest.approx(488_000, abs=1000)
    # a parameter set in the wrong type is refused as PX4 refuses it (and said)
    c.mav.param_set_send(1, 1, b"PD_GRIPPER_EN", 0.0, 9)
    err = c.recv_match("PARAM_ERROR", 3.0)
    assert err is not None and err.param_id == "PD_GRIPPER_EN"
    assert c.recv_match("STATUSTEXT", 3.0, lambda m: "PD_GRIPPER_EN" in m.text and "INT32" in m.text) is not None
    c.mav.param_request_read_send(1, 1, b"PD_GRIPPER_EN", -1)
    assert int32(c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id == "PD_GRIPPER_EN")) == 1
    # and in its own type it is set (bytewise), as MAVSDK's set_param_int / QGC do
    c.mav.param_set_send(1, 1, b"NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 2))[0], 6)
    pv = c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id == "NAV_DLL_ACT")
    assert pv is not None and pv.param_type == 6 and int32(pv) == 2


def test_qgc_takeoff_change_altitude_goto_return(sitl):
    s = sitl(duration=0.0, speed=4.0)
    c = s.gcs
    home = home_position(c)
    home_alt = home.altitude / 1000.0
    frame = LocalFrame(home.latitude * 1e-7, home.longitude * 1e-7, home_alt)
    # QGC's Takeoff: NAV_TAKEOFF (COMMAND_LONG) while disarmed, p7 = altitudeAMSL + the slider (2.5 m)
    end = time.monotonic() + 30
    while True:  # until the pre-arm checks pass (QGC greys the button out before)
        p7 = altitude_amsl(c) + 2.5
        c.mav.command_long_send(1, 1, MAV_CMD_NAV_TAKEOFF, 0, -1, 0, 0, math.nan, math.nan, math.nan, p7)
        ack = ack_of(c, MAV_CMD_NAV_TAKEOFF)
        assert ack is not None and ack.result == 0, ack  # accepted while disarmed
        c.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)  # after the ACK
        if ack_of(c, MAV_CMD_COMPONENT_ARM_DISARM).result == 0:
            break
        assert time.monotonic() < end, c.statustext[-5:]
        time.sleep(0.5)
    assert wait_mode(c, HOLD, 40, armed=True) is not None, c.statustext[-5:]
    t_hover = c.recv_match("GLOBAL_POSITION_INT", 3.0).time_boot_ms / 1000 + 3.0
    # change altitude (+1.0 m): DO_REPOSITION, CHANGE_MODE, only p7 = home AMSL + relative + change
    gp = c.recv_match("GLOBAL_POSITION_INT", 3.0)
    while gp.time_boot_ms / 1000 < t_hover:
        gp = c.recv_match("GLOBAL_POSITION_INT", 3.0)
    t_alt = gp.time_boot_ms / 1000
    new_amsl = home_alt + gp.relative_alt / 1000 + 1.0
    c.mav.command_long_send(1, 1, MAV_CMD_DO_REPOSITION, 0, -1, CHANGE_MODE, 0, math.nan, math.nan, math.nan,
                            new_amsl)
    assert ack_of(c, MAV_CMD_DO_REPOSITION).result == 0
    assert c.recv_match("GLOBAL_POSITION_INT", 30, lambda m: abs(m.relative_alt / 1000 - 3.5) < 0.1) is not None
    # go to location: COMMAND_INT DO_REPOSITION, MAV_FRAME_GLOBAL, z = the vehicle's altitudeAMSL
    lat, lon, _ = frame.to_global(4.0, -3.0, 0.0)
    c.mav.command_int_send(1, 1, 0, MAV_CMD_DO_REPOSITION, 0, 0, -1, CHANGE_MODE, 0, math.nan,
                           int(round(lat * 1e7)), int(round(lon * 1e7)), altitude_amsl(c))
    assert ack_of(c, MAV_CMD_DO_REPOSITION).result == 0
    lp = c.recv_match("LOCAL_POSITION_NED", 40, lambda m: math.hypot(m.x - 4.0, m.y + 3.0) < 0.2)
    assert lp is not None
    t_goto = lp.time_boot_ms / 1000 + 3.0
    # a DO_REPOSITION in a frame the fc does not handle is refused with the reason
    c.mav.command_int_send(1, 1, 7, MAV_CMD_DO_REPOSITION, 0, 0, -1, CHANGE_MODE, 0, math.nan, 0, 0, 1.0)
    assert ack_of(c, MAV_CMD_DO_REPOSITION).result != 0
    assert c.recv_match("STATUSTEXT", 3.0, lambda m: "frame 7 not supported" in m.text) is not None
    c.drain(1.0)
    # Return: the SET_MODE message, custom mode AUTO.RTL
    set_mode(c, RTL)
    assert wait_mode(c, RTL, 5) is not None
    assert c.recv_match("HEARTBEAT", 90, lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128) is not None, \
        c.statustext[-8:]
    t_end = c.recv_match("LOCAL_POSITION_NED", 3.0).time_boot_ms / 1000
    texts = " | ".join(c.statustext)
    assert "RTL: land at destination" in texts and "Disarmed: landed" in texts
    truth = stop_and_truth(s)
    climb = [-z for t, z in zip(truth["t"], truth["z"]) if t_hover <= t <= t_alt]
    assert mean(climb) == pytest.approx(2.5, abs=0.1)  # the slider's height, above home (truth)
    assert max(-z for z in truth["z"]) < 2.5 + 1.0 + 0.2
    at = truth_at(truth, t_goto)
    assert math.hypot(at["x"] - 4.0, at["y"] + 3.0) < 0.25 and -at["z"] == pytest.approx(3.5, abs=0.15)
    last = truth_at(truth, t_end)
    assert math.hypot(last["x"], last["y"]) < 0.3 and -last["z"] < 0.05  # landed at home


def _upload(c, items, mtype: int = 0):
    """QGC's upload: MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT ... -> MISSION_ACK."""
    c.mav.mission_count_send(1, 1, len(items), mtype)
    while True:
        m = c.recv_match(["MISSION_REQUEST_INT", "MISSION_ACK"], 3.0)
        assert m is not None
        if m.get_type() == "MISSION_ACK":
            return m
        it = items[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, it[0], it[1], 0, 1, *it[2:], mtype)


def test_qgc_plan_with_gripper_and_return_started_as_qgc_does(sitl):
    """Takeoff / waypoints / gripper / RTL, with the empty fence and rally lists QGC uploads with
    every plan, started with SET_MODE AUTO.MISSION while disarmed and then armed (QGC's Start
    Mission). The payload is released over the second waypoint and the vehicle lands at home."""
    s = sitl(scenario="missions/payload_scenario.toml", duration=0.0, speed=4.0)
    c = s.gcs
    home = home_position(c)
    frame = LocalFrame(home.latitude * 1e-7, home.longitude * 1e-7, home.altitude / 1000.0)

    def wp(n, e):
        lat, lon, _ = frame.to_global(n, e, 0.0)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    x1, y1 = wp(3.0, 0.0)
    x2, y2 = wp(3.0, 3.0)
    items = [  # (frame, command, p1, p2, p3, p4, x, y, z)
        (3, 22, 0, 0, 0, math.nan, 0, 0, 1.5),
        (3, 16, 0, 0, 0, math.nan, x1, y1, 1.5),
        (3, 16, 1.0, 0, 0, math.nan, x2, y2, 1.5),
        (2, 211, 1, 0, 0, 0, 0, 0, 0),  # DO_GRIPPER release
        (3, 19, 3.0, 0, 0, math.nan, x2, y2, 1.5),
        (2, 20, 0, 0, 0, 0, 0, 0, 0),  # NAV_RETURN_TO_LAUNCH
    ]
    assert _upload(c, items).type == 0
    assert _upload(c, [], 1).type == 0 and _upload(c, [], 2).type == 0
    end = time.monotonic() + 30
    while True:
        set_mode(c, MISSION)
        assert wait_mode(c, MISSION, 5, armed=False) is not None, c.statustext[-5:]
        c.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        if ack_of(c, MAV_CMD_COMPONENT_ARM_DISARM).result == 0:
            break
        assert time.monotonic() < end, c.statustext[-5:]
        time.sleep(0.5)
    reached = set()
    end = time.monotonic() + 120
    disarmed = None
    while time.monotonic() < end:
        m = c.recv(0.1)
        if m is None:
            continue
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.add(m.seq)
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.custom_mode == RTL \
                and not m.base_mode & 128:
            disarmed = m
            break
    assert disarmed is not None, c.statustext[-10:]
    assert reached == set(range(len(items))), (reached, c.statustext[-10:])
    t_end = c.recv_match("LOCAL_POSITION_NED", 3.0).time_boot_ms / 1000
    truth = stop_and_truth(s)
    assert min(truth["mass"]) < max(truth["mass"]) - 0.1  # the payload (0.15 kg) was released
    i_drop = next(i for i in range(1, len(truth["mass"])) if truth["mass"][i] < truth["mass"][i - 1])
    assert math.hypot(truth["x"][i_drop] - 3.0, truth["y"][i_drop] - 3.0) < 0.35  # over the second waypoint
    last = truth_at(truth, t_end)
    assert math.hypot(last["x"], last["y"]) < 0.3 and -last["z"] < 0.05
