"""Hostile values, one test per refusal class: commands (DENIED + the reason), offboard setpoints
(refused or clamped, said), parameters (not applied), mission items (upload refused), and the flight
envelope (GF_MAX_HOR_DIST / GF_MAX_VER_DIST, MPC_XY_VEL_MAX, MPC_TILTMAX_AIR) judged by ground truth."""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from test_gcs import Bench  # noqa: E402

from bench.rig import Rig, hover_scenario  # noqa: E402
from fc import commander as C  # noqa: E402
from fc import mission as M  # noqa: E402

ML = mavutil.mavlink
NAN, INF = math.nan, math.inf
BASE = str(ROOT / "scenarios" / "robust_hover.toml")


@pytest.fixture
def bench():
    b = Bench()
    b.run(0.5)
    yield b
    b.close()


def flying_bench(b: Bench):
    assert b.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    assert b.command(ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.0).result == 0
    b.run(4.0)
    assert b.c.in_air and b.c.mode == "HOLD"


def statustexts(msgs) -> list[tuple[int, str]]:
    """(severity, text) of every STATUSTEXT, chunks (same id) joined."""
    out, parts = [], {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            out.append((m.severity, m.text))
        else:
            parts.setdefault(m.id, [m.severity, ""])[1] += m.text
    return out + [(sev, t) for sev, t in parts.values()]


def said(b: Bench, text: str, sim_s: float = 0.3, since: int = 0) -> str:
    """The first STATUSTEXT (chunks joined) containing ``text`` among everything received since
    inbox index ``since`` (stepping ``sim_s`` more first)."""
    b.run(sim_s)
    for _sev, t in statustexts(b.inbox[0][since:]):
        if text in t:
            return t
    raise AssertionError(f"no STATUSTEXT with {text!r}: {statustexts(b.inbox[0][since:])[-6:]}")


def denied_with_reason(b: Bench, cmd, *p, text: str):
    n = len(b.inbox[0])
    ack = b.command(cmd, *p)
    assert ack is not None and ack.result == ML.MAV_RESULT_DENIED, ack
    return said(b, text, since=n)


# --- commands ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("cmd,params,text", [
    (ML.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,), "param1 nan"),
    (ML.MAV_CMD_COMPONENT_ARM_DISARM, (INF,), "param1 is infinite"),
    (ML.MAV_CMD_COMPONENT_ARM_DISARM, (1e30,), "use 1 arm, 0 disarm"),
    (ML.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, INF), "infinite"),
    (ML.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, 1e30), "not plausible"),
    (ML.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, 488.0 + 40.0), "GF_MAX_VER_DIST"),  # p7 AMSL
    (ML.MAV_CMD_NAV_LAND, (0, 0, 0, NAN, -INF), "infinite"),
    (ML.MAV_CMD_DO_SET_MODE, (129, NAN, 0), "not a number"),
    (ML.MAV_CMD_DO_SET_MODE, (129, 1e9, 0), "out of range"),
    (ML.MAV_CMD_DO_SET_MODE, (129, 99, 0), "not supported"),
    (ML.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, 1e30, 8.5, 500.0), "out of range"),
    (ML.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, NAN, NAN, 1e9), "not plausible"),
    (ML.MAV_CMD_DO_REPOSITION, (-1, 0, 0, 1e6, NAN, NAN, NAN), "yaw"),
    (ML.MAV_CMD_DO_CHANGE_SPEED, (1, INF), "infinite"),
    (ML.MAV_CMD_DO_GRIPPER, (1, NAN), "action"),
])
def test_hostile_command_values_denied_with_reason(bench, cmd, params, text):
    flying_bench(bench)
    mode, armed = bench.c.mode, bench.c.armed
    refused0 = bench.c.refused
    denied_with_reason(bench, cmd, *params, text=text)
    assert bench.c.mode == mode and bench.c.armed == armed
    if "not supported" not in text and "GF_" not in text:
        assert bench.c.refused > refused0  # counted: SYS_STATUS errors_count2


def test_reposition_outside_the_fence_is_denied(bench):
    flying_bench(bench)
    f = bench.c.frame
    lat, lon, _ = f.to_global(200.0, 0.0, 0.0)  # 200 m north: beyond GF_MAX_HOR_DIST (50 m)
    why = denied_with_reason(bench, ML.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, NAN, text="GF_MAX_HOR_DIST")
    assert "200 m from home" in why


def test_speed_above_the_limit_is_clamped_and_said(bench):
    flying_bench(bench)
    n = len(bench.inbox[0])
    ack = bench.command(ML.MAV_CMD_DO_CHANGE_SPEED, 1, 50.0)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    said(bench, "clamped to MPC_XY_VEL_MAX", since=n)
    assert bench.c.runner.speed_xy == pytest.approx(bench.h.store.get("MPC_XY_VEL_MAX") if "MPC_XY_VEL_MAX" in bench.h.store else 5.0)


# --- offboard setpoints ------------------------------------------------------------------------------
@pytest.mark.parametrize("field,value,text", [
    ("x", NAN, "x is NaN"), ("z", INF, "z is infinite"), ("vy", -INF, "vy is infinite"),
    ("x", 1e7, "not plausible"), ("yaw", NAN, "yaw is NaN"), ("yaw", 1e5, "not plausible"),
])
def test_hostile_setpoint_refused_and_not_a_fresh_setpoint(bench, field, value, text):
    flying_bench(bench)
    n = len(bench.inbox[0])
    vals = dict(x=0.0, y=0.0, z=-1.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0)
    vals[field] = value
    for _ in range(10):  # only bad setpoints: OFFBOARD must stay refused (they are not 'fresh')
        bench.mav.set_position_target_local_ned_send(0, 1, 1, ML.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000,
                                                     vals["x"], vals["y"], vals["z"], vals["vx"], vals["vy"],
                                                     vals["vz"], 0, 0, 0, vals["yaw"], 0)
        bench.run(0.05)
    assert text in said(bench, "Offboard setpoint refused", since=n)
    ack = bench.command(ML.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    assert ack.result == ML.MAV_RESULT_DENIED and bench.c.mode == "HOLD"


def test_setpoint_outside_the_envelope_is_clamped_and_said(bench):
    flying_bench(bench)
    c = bench.c
    h = c.home
    assert c.offboard_setpoint(c.now_us, 1, 2552, h.x + 500.0, h.y, h.z - 100.0, 0, 0, 0, 0, 0)
    ob = c.nav.offboard
    # held CLAMP_MARGIN_M (0.3 m) inside the limits (hovering at a limit breaches it with every noise crossing)
    assert math.hypot(ob.x - h.x, ob.y - h.y) == pytest.approx(49.7) and h.z - ob.z == pytest.approx(29.7)
    assert c.offboard_setpoint(c.now_us, 1, 0b0000_1100_0111, 0, 0, 0, 30.0, 40.0, -20.0, 0, 0)  # velocities
    assert math.hypot(ob.vx, ob.vy) == pytest.approx(c.env.max_vxy) and ob.vz == pytest.approx(-c.env.max_vup)
    t = said(bench, "Offboard setpoint clamped")
    assert "GF_MAX_HOR_DIST" in t and "GF_MAX_VER_DIST" in t


# --- parameters ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [NAN, INF, -INF, 1e30, -3.4e38])
def test_hostile_parameter_values_not_applied(bench, value):
    store = bench.h.store
    old = store.get("NAV_ACC_RAD")
    bench.mav.param_set_send(1, 1, b"NAV_ACC_RAD", value, ML.MAV_PARAM_TYPE_REAL32)
    err = bench.wait("PARAM_ERROR", sim_s=0.5)
    assert err is not None and err.error == ML.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    pv = bench.wait("PARAM_VALUE", lambda m: m.param_id == "NAV_ACC_RAD", 0.5)
    assert pv.param_value == pytest.approx(old) and store.get("NAV_ACC_RAD") == old
    assert bench.c.refused >= 1


# --- mission items ------------------------------------------------------------------------------------
def _upload(b: Bench, items):
    b.mav.mission_count_send(1, 1, len(items), 0)
    for _ in range(len(items) + 1):
        m = b.wait(None, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 1.0)
        if m is None or m.get_type() == "MISSION_ACK":
            return m
        it = items[m.seq]
        b.mav.mission_item_int_send(1, 1, m.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
                                    it.param4, it.x, it.y, it.z, 0)
    return b.wait("MISSION_ACK", sim_s=1.0)


@pytest.mark.parametrize("kind", ["alt_inf", "alt_absurd", "alt_fence", "far", "hold_inf", "lat"])
def test_hostile_mission_items_refused(bench, kind):
    f = bench.c.frame
    lat, lon, _ = f.to_global(5.0, 0.0, 0.0)
    ok = M.MissionItem(0, M.FRAME_GLOBAL_RELATIVE_ALT_INT, M.NAV_TAKEOFF, z=1.0)
    wp = dict(seq=1, frame=M.FRAME_GLOBAL_RELATIVE_ALT_INT, command=M.NAV_WAYPOINT, x=int(lat * 1e7),
              y=int(lon * 1e7), z=1.5)
    if kind == "alt_inf":
        wp["z"] = INF
    elif kind == "alt_absurd":
        wp["z"] = 1e30
    elif kind == "alt_fence":
        wp["z"] = 40.0  # above GF_MAX_VER_DIST 30 m
    elif kind == "far":
        lat2, lon2, _ = f.to_global(0.0, 80.0, 0.0)  # beyond GF_MAX_HOR_DIST 50 m
        wp["x"], wp["y"] = int(lat2 * 1e7), int(lon2 * 1e7)
    elif kind == "hold_inf":
        wp["param1"] = INF
    else:
        wp["x"] = 950000000  # 95 degrees
    n = len(bench.inbox[0])
    ack = _upload(bench, [ok, M.MissionItem(**wp)])
    assert ack is not None and ack.type != ML.MAV_MISSION_ACCEPTED
    said(bench, "Mission rejected", since=n)
    assert len(bench.c.mission) == 0  # nothing stored


# --- the flight envelope in flight (ground truth) ------------------------------------------------------
def test_far_offboard_target_flies_clamped_within_speed_and_tilt_limits():
    r = Rig(hover_scenario(BASE), params={"GF_MAX_HOR_DIST": 4.0, "MPC_XY_VEL_MAX": 1.5, "MPC_TILTMAX_AIR": 20.0})
    r.take_off(1.0)
    c = r.c
    h = c.home
    p = r.world.truth
    speeds = []
    for k in range(200):  # 20 s of setpoints 1 km away at 20 Hz
        c.offboard_setpoint(c.now_us, 1, 2552, h.x + 1000.0, h.y, h.z - 1.0, 0, 0, 0, 0, 0)
        if k == 2:
            assert c.set_mode_name("OFFBOARD")[0] == C.ACCEPTED
        r.run(0.1)
        speeds.append(math.hypot(p.vx, p.vy))
    d = math.hypot(p.x - h.x, p.y - h.y)
    assert d == pytest.approx(4.0, abs=0.5)  # stopped at the fence, not 1 km away
    assert max(speeds) < 1.5 * 1.15  # MPC_XY_VEL_MAX (reference and position loop)
    assert max(r.track.tilt_deg) < 20.0 + 3.0  # MPC_TILTMAX_AIR (position loop, every step)
    assert any("clamped" in t and "GF_MAX_HOR_DIST" in t for t in r.texts())
