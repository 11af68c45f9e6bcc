"""Commander / navigator / mission runner without processes or sockets (a kinematic stand-in core)."""
from __future__ import annotations

import math

import pytest
from gcs_harness import KinematicCore, make_store

from fc import commander as C
from fc import mission as M

DT_US = 4000  # 250 Hz


class Rig:
    """Commander on a KinematicCore, stepped in simulated time."""

    def __init__(self, **core_kw):
        self.store = make_store()
        self.core = KinematicCore(self.store, **core_kw)
        self.c = C.Commander(self.store, self.core)
        self.t = 0
        self.sp = None
        self.states = []

    def step(self, seconds: float = 0.0, until=None, max_s: float = 60.0):
        n = int(round(seconds * 1e6 / DT_US)) if until is None else int(max_s * 1e6 / DT_US)
        for _ in range(max(1, n)):
            self.t += DT_US
            self.sp = self.c.update(self.t, self.core.est)
            self.core.step(self.t, self.sp, self.c.armed, self.c.gripper)
            if not self.states or self.states[-1] != self.c.landed_state:
                self.states.append(self.c.landed_state)
            if until is not None and until():
                return True
        return until is None

    def texts(self):
        out = [t for _, t in self.c.events]
        self.c.events.clear()
        return out

    @property
    def alt(self):
        return -self.core.est.z


@pytest.fixture
def rig():
    r = Rig()
    r.step(0.5)
    return r


def test_custom_mode_layout():
    assert C.custom_mode_of(4, 3) == (4 << 16) | (3 << 24) == 50593792
    assert C.custom_mode_of(6, 0) == 6 << 16
    assert C.MODES == {"HOLD": (4, 3), "TAKEOFF": (4, 2), "LAND": (4, 6), "MISSION": (4, 4),
                       "RTL": (4, 5), "OFFBOARD": (6, 0)}
    assert C.parse_mode_name("loiter") == (4, 3) and C.parse_mode_name("POSCTL") is None


def test_boot_state(rig):
    c = rig.c
    assert not c.armed and c.mode == "HOLD" and c.system_status == C.STATE_STANDBY
    assert c.landed_state == C.LANDED_ON_GROUND
    assert rig.sp.idle
    assert c.home is not None and abs(c.home.lat - 47.397742) < 1e-9  # home set at the first fix
    assert c.armable


def test_arming_refused_until_estimate_valid():
    r = Rig(valid_after_s=2.0)
    r.step(0.5)
    res, why = r.c.arm(r.t)
    assert res == C.DENIED and "not valid" in why
    assert not r.c.armed
    assert any("Arming denied" in t for t in r.texts())
    r.step(2.0)
    assert r.c.arm(r.t)[0] == C.ACCEPTED and r.c.armed


@pytest.mark.parametrize("what,expect", [
    ("nan", "not finite"), ("gyro", "gyro unhealthy"), ("tilt", "not level"), ("converged", "not converged")])
def test_arming_checks(rig, what, expect):
    e = rig.core.est
    if what == "nan":
        e.x = math.nan
    elif what == "gyro":
        rig.core.healthy["gyro"] = False
    elif what == "tilt":
        e.roll = 0.8
    elif what == "converged":
        e.converged = False
    ok, why = rig.c.preflight_check()
    assert not ok and expect in why
    assert rig.c.arm(rig.t)[0] == C.DENIED


def test_force_arm_skips_checks(rig):
    rig.core.healthy["mag"] = False
    assert rig.c.arm(rig.t)[0] == C.DENIED
    assert rig.c.arm(rig.t, force=True)[0] == C.ACCEPTED


def test_arm_is_idempotent_and_flags_heartbeat(rig):
    c = rig.c
    c.changed = False
    assert c.arm(rig.t) == (C.ACCEPTED, "")
    assert c.changed and c.armed
    assert c.home.z == pytest.approx(rig.core.est.z)
    rig.texts()
    c.changed = False
    assert c.arm(rig.t) == (C.ACCEPTED, "")
    assert not c.changed and rig.texts() == []
    assert c.disarm(rig.t)[0] == C.ACCEPTED and not c.armed
    assert c.disarm(rig.t)[0] == C.ACCEPTED


def test_idle_on_ground_and_preflight_auto_disarm(rig):
    c = rig.c
    c.arm(rig.t)
    rig.step(1.0)
    assert rig.sp.idle and c.armed
    limit = rig.store.get("COM_DISARM_PRFLT")
    rig.step(limit - 1.5)
    assert c.armed
    rig.step(1.0)
    assert not c.armed
    assert any("no takeoff" in t for t in rig.texts())


def amsl(rig, rel: float) -> float:
    """NAV_TAKEOFF's p7 (AMSL, PX4) for ``rel`` m above home."""
    return rig.c.home.alt + rel


def test_takeoff_accepted_while_disarmed_climbs_when_armed(rig):
    """QGroundControl's Takeoff: NAV_TAKEOFF while disarmed (p7 AMSL), arm after the ACK."""
    c = rig.c
    assert c.takeoff(amsl(rig, 2.0), rig.t) == (C.ACCEPTED, "")
    assert c.mode == "TAKEOFF" and not c.armed and not c.in_air
    assert c.takeoff(amsl(rig, 2.0), rig.t) == (C.ACCEPTED, "")  # a repeat
    rig.step(0.5)
    assert rig.alt < 0.01  # nothing happens before arming
    assert c.arm(rig.t)[0] == C.ACCEPTED
    assert c.in_air and c.landed_state == C.LANDED_TAKEOFF
    assert rig.step(until=lambda: c.mode == "HOLD", max_s=20)
    assert rig.alt == pytest.approx(2.0, abs=0.25)
    assert "Takeoff complete: HOLD" in rig.texts()


def test_takeoff_mode_while_disarmed_climbs_to_mis_takeoff_alt(rig):
    c = rig.c
    assert c.set_mode(4, 2, rig.t)[0] == C.ACCEPTED and c.mode == "TAKEOFF"
    assert any("Using minimum takeoff altitude" in t for t in rig.texts())
    c.arm(rig.t)
    assert rig.step(until=lambda: c.mode == "HOLD", max_s=20)
    assert rig.alt == pytest.approx(rig.store.get("MIS_TAKEOFF_ALT"), abs=0.25)


def test_takeoff_hold_land_autodisarm(rig):
    c = rig.c
    c.arm(rig.t)
    assert c.takeoff(math.nan, rig.t)[0] == C.ACCEPTED
    assert c.mode == "TAKEOFF" and c.landed_state == C.LANDED_TAKEOFF
    rig.step(0.01)
    assert not rig.sp.idle
    assert rig.step(until=lambda: c.mode == "HOLD", max_s=20)
    assert rig.alt == pytest.approx(rig.store.get("MIS_TAKEOFF_ALT"), abs=0.25)
    assert c.landed_state == C.LANDED_IN_AIR
    # a repeated take-off command changes nothing
    rig.texts()
    assert c.takeoff(math.nan, rig.t)[0] == C.ACCEPTED
    rig.step(1.0)
    assert c.in_air
    assert c.land(rig.t)[0] == C.ACCEPTED and c.mode == "LAND" and c.landed_state == C.LANDED_LANDING
    assert c.land(rig.t)[0] == C.ACCEPTED  # idempotent
    assert rig.step(until=lambda: not c.in_air, max_s=20)
    t_land = rig.t
    assert rig.alt < 0.05 and rig.sp.idle and c.armed
    rig.step(until=lambda: not c.armed, max_s=10)
    dt = (rig.t - t_land) / 1e6
    assert dt == pytest.approx(rig.store.get("COM_DISARM_LAND"), abs=0.05)
    assert rig.states == [1, 3, 2, 4, 1]
    texts = rig.texts()
    assert "Landing detected" in texts and "Disarmed: landed" in texts


def test_takeoff_altitude_argument_and_range(rig):
    c = rig.c
    c.arm(rig.t)
    assert c.takeoff(math.inf, rig.t)[0] == C.DENIED
    assert c.takeoff(1e9, rig.t)[0] == C.DENIED  # not plausible
    rig.texts()
    assert c.takeoff(amsl(rig, 0.2), rig.t)[0] == C.ACCEPTED  # below home + MIS_TAKEOFF_ALT: raised to it
    assert f"Using minimum takeoff altitude: {rig.store.get('MIS_TAKEOFF_ALT'):.2f} m" in rig.texts()
    rig.step(until=lambda: c.mode == "HOLD", max_s=20)
    assert rig.alt == pytest.approx(rig.store.get("MIS_TAKEOFF_ALT"), abs=0.25)
    assert c.takeoff(amsl(rig, 2.0), rig.t)[0] == C.ACCEPTED
    rig.step(until=lambda: c.mode == "HOLD", max_s=20)
    assert rig.alt == pytest.approx(2.0, abs=0.25)


def test_takeoff_when_already_higher_holds(rig):
    c = rig.c
    _fly(rig, 2.0)
    assert c.takeoff(amsl(rig, 1.0), rig.t)[0] == C.ACCEPTED
    assert c.mode == "HOLD"
    rig.step(2.0)
    assert rig.alt == pytest.approx(2.0, abs=0.1)


def test_offboard_left_when_setpoints_stop_even_disarmed(rig):
    c = rig.c
    c.offboard_setpoint(rig.t, 1, 2552, 0, 0, -1, 0, 0, 0, 0, 0)
    assert c.set_mode(6, 0, rig.t)[0] == C.ACCEPTED
    rig.step(1.0)
    assert c.mode == "HOLD"


def test_disarm_in_air_needs_force(rig):
    c = rig.c
    c.arm(rig.t)
    c.takeoff(amsl(rig, 1.0), rig.t)
    rig.step(2.0)
    res, why = c.disarm(rig.t)
    assert res == C.DENIED and "not landed" in why and c.armed
    assert c.disarm(rig.t, force=True)[0] == C.ACCEPTED and not c.armed


def test_unsupported_modes_denied(rig):
    for main, name in ((3, "POSCTL"), (2, "ALTCTL"), (1, "MANUAL")):
        res, why = rig.c.set_mode(main, 0, rig.t)
        assert res == C.DENIED and name in why
    assert rig.c.set_mode(4, 1, rig.t)[0] == C.DENIED  # AUTO.READY
    assert rig.c.mode == "HOLD"


def test_mode_change_while_disarmed(rig):
    c = rig.c
    assert c.set_mode(4, 6, rig.t)[0] == C.ACCEPTED and c.mode == "LAND"
    c.arm(rig.t)
    assert c.mode == "HOLD"  # arming out of LAND (or RTL) selects HOLD
    assert c.set_mode(4, 3, rig.t) == (C.ACCEPTED, "")


def _fly(rig, alt=1.0):
    c = rig.c
    c.arm(rig.t)
    c.takeoff(amsl(rig, alt), rig.t)
    rig.step(until=lambda: c.mode == "HOLD", max_s=20)
    rig.step(0.5)
    rig.texts()


def test_offboard_needs_fresh_setpoints_and_falls_back(rig):
    c = rig.c
    _fly(rig)
    res, why = c.set_mode(6, 0, rig.t)
    assert res == C.DENIED and "setpoint" in why
    # MAVSDK: position + yaw (type_mask 2552), frame LOCAL_NED
    c.offboard_setpoint(rig.t, 1, 2552, 1.0, 0.5, -1.5, 0, 0, 0, 0.0, 0)
    assert c.set_mode(6, 0, rig.t)[0] == C.ACCEPTED and c.mode == "OFFBOARD"
    for _ in range(60):  # 20 Hz stream for 3 s
        c.offboard_setpoint(rig.t, 1, 2552, 1.0, 0.5, -1.5, 0, 0, 0, 0.0, 0)
        rig.step(0.05)
    e = rig.core.est
    assert (e.x, e.y, e.z) == pytest.approx((1.0, 0.5, -1.5), abs=0.05)
    assert c.mode == "OFFBOARD"
    t_stop = rig.t
    rig.step(until=lambda: c.mode != "OFFBOARD", max_s=2)
    assert c.mode == "HOLD"
    assert (rig.t - t_stop) / 1e6 == pytest.approx(rig.store.get("COM_OF_LOSS_T"), abs=0.06)
    assert "Offboard setpoints lost: HOLD" in rig.texts()
    assert c.in_air


def test_offboard_velocity_and_body_frame(rig):
    c = rig.c
    _fly(rig)
    e = rig.core.est
    # velocity only (type_mask: ignore position, accel, yaw rate): 0.5 m/s north
    mask_vel = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048
    c.offboard_setpoint(rig.t, 1, mask_vel, 0, 0, 0, 0.5, 0.0, 0.0, 0, 0)
    c.set_mode(6, 0, rig.t)
    x0 = e.x
    for _ in range(20):
        c.offboard_setpoint(rig.t, 1, mask_vel, 0, 0, 0, 0.5, 0.0, 0.0, 0, 0)
        rig.step(0.05)
    assert e.x - x0 == pytest.approx(0.5 * 1.0, abs=0.15)
    assert e.vx == pytest.approx(0.5, abs=0.05)
    # MAVProxy `position 1 0 0`: BODY_NED (8), type_mask 3576, relative to position and heading
    e.yaw = math.pi / 2  # facing east: body-forward is east
    x1, y1, z1 = e.x, e.y, e.z
    c.offboard_setpoint(rig.t, 8, 3576, 1.0, 0.0, 0.0, 0, 0, 0, 0, 0)
    ob = c.nav.offboard
    assert (ob.x, ob.y, ob.z) == pytest.approx((x1, y1 + 1.0, z1), abs=1e-9)
    assert math.isnan(ob.vx) and math.isnan(ob.yaw)
    assert not c.offboard_setpoint(rig.t, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0)  # unsupported frame ignored


def test_offboard_takes_off_from_ground(rig):
    c = rig.c
    c.arm(rig.t)
    c.offboard_setpoint(rig.t, 1, 2552, 0, 0, -1.0, 0, 0, 0, 0, 0)
    assert c.set_mode(6, 0, rig.t)[0] == C.ACCEPTED
    for _ in range(60):
        c.offboard_setpoint(rig.t, 1, 2552, 0, 0, -1.0, 0, 0, 0, 0, 0)
        rig.step(0.05)
    assert c.in_air and rig.alt == pytest.approx(1.0, abs=0.05)


def test_reposition(rig):
    c = rig.c
    assert c.reposition(47.3978, 8.5456, 489.0, now_us=rig.t)[0] == C.DENIED  # not flying
    _fly(rig)
    f = c.frame
    lat, lon, _ = f.to_global(2.0, -1.0, 0.0)
    assert c.reposition(lat, lon, f.alt0 + 1.5, math.nan, math.nan, rig.t)[0] == C.ACCEPTED
    assert c.mode == "HOLD"
    rig.texts()
    assert c.reposition(lat, lon, f.alt0 + 1.5, math.nan, math.nan, rig.t) == (C.ACCEPTED, "")  # repeat
    rig.step(8.0)
    e = rig.core.est
    assert (e.x, e.y, e.z) == pytest.approx((2.0, -1.0, -1.5), abs=0.1)


def test_gripper(rig):
    c = rig.c
    assert c.gripper == 0.0
    assert c.set_gripper(0)[0] == C.ACCEPTED and c.gripper == 1.0
    assert c.set_gripper(1)[0] == C.ACCEPTED and c.gripper == -1.0
    assert c.set_gripper(7)[0] == C.DENIED and c.gripper == -1.0


def test_rtl(rig):
    c = rig.c
    assert c.rtl(rig.t)[0] == C.DENIED
    _fly(rig)
    c.offboard_setpoint(rig.t, 1, 2552, 3.0, 2.0, -1.0, 0, 0, 0, 0, 0)
    c.set_mode(6, 0, rig.t)
    for _ in range(60):
        c.offboard_setpoint(rig.t, 1, 2552, 3.0, 2.0, -1.0, 0, 0, 0, 0, 0)
        rig.step(0.05)
    assert c.set_mode(4, 5, rig.t)[0] == C.ACCEPTED and c.mode == "RTL"
    rig.step(until=lambda: not c.in_air, max_s=40)
    e = rig.core.est
    assert math.hypot(e.x - c.home.x, e.y - c.home.y) < 0.3
    assert -e.z < 0.05


def test_data_link_loss_action(rig):
    c = rig.c
    c.clock = lambda: rig.t * 1e-6  # the link is judged on the wall clock; here it follows sim time
    rig.store.set("NAV_DLL_ACT", 3)  # LAND
    c.gcs_heartbeat(rig.t)
    _fly(rig)
    rig.store.set("COM_DL_LOSS_T", 2.0)  # (after the take-off, which may itself last 2 s)
    c.gcs_heartbeat(rig.t)
    rig.step(until=lambda: c.mode == "LAND", max_s=5)
    assert "Data link lost: LAND" in rig.texts()
    c.gcs_heartbeat(rig.t)
    assert "Data link regained" in rig.texts()


def test_nonfinite_estimate_is_critical(rig):
    c = rig.c
    rig.core.est.z = math.nan
    c.update(rig.t + DT_US, rig.core.est)
    assert c.system_status == C.STATE_CRITICAL
    assert "State estimate not finite" in rig.texts()


# --- missions ---------------------------------------------------------------------------------------
def _items(rig, spec):
    """spec: list of (command, n, e, alt_rel, p1, p2) in metres about home; DO items with n=e=None."""
    f = rig.c.frame
    out = []
    for k, (cmd, n, e, alt, p1, p2) in enumerate(spec):
        if n is None:
            out.append(M.MissionItem(k, M.FRAME_MISSION, cmd, param1=p1, param2=p2))
        else:
            lat, lon, _ = f.to_global(n, e, 0.0)
            out.append(M.MissionItem(k, M.FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, param1=p1, param2=p2,
                                     x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt))
    return out


def test_mission_denied_without_items(rig):
    res, why = rig.c.mission_start(0, rig.t)
    assert res == C.DENIED and "no valid mission" in why
    assert rig.c.set_mode(4, 4, rig.t)[0] == C.DENIED


def test_mission_with_payload_drop(rig):
    c = rig.c
    c.mission.replace(_items(rig, [
        (M.NAV_TAKEOFF, 0, 0, 1.5, 0, 0),
        (M.NAV_WAYPOINT, 2, 0, 1.5, 0, 0),
        (M.DO_CHANGE_SPEED, None, None, 0, 1, 0.5),
        (M.NAV_WAYPOINT, 2, 2, 1.5, 1.0, 0),
        (M.DO_GRIPPER, None, None, 0, 1, 0),
        (M.NAV_LOITER_TIME, 2, 2, 1.5, 3.0, 0),
        (M.NAV_LAND, 0, 2, 0.0, 0, 0),
    ]))
    c.mission_changed()
    c.arm(rig.t)
    assert c.mission_start(0, rig.t)[0] == C.ACCEPTED and c.mode == "MISSION"
    assert c.mission_start(0, rig.t) == (C.ACCEPTED, "")  # a repeat does not restart
    reached_at = {}
    max_alt = 0.0

    def watch():
        nonlocal max_alt
        max_alt = max(max_alt, rig.alt)
        while c.reached:
            reached_at[c.reached.popleft()] = rig.t
        return not c.armed

    assert rig.step(until=watch, max_s=80)
    assert sorted(reached_at) == list(range(7))
    assert 1.4 < max_alt < 1.7
    assert c.gripper == 1.0  # released
    assert reached_at[4] == reached_at[3]  # the DO item right after its waypoint
    assert (reached_at[5] - reached_at[4]) / 1e6 >= 3.0  # loiter time
    assert c.nav.behaviour == "IDLE" and not c.in_air
    e = rig.core.est
    assert (e.x, e.y) == pytest.approx((0.0, 2.0), abs=0.35)
    assert c.runner.finished
    texts = rig.texts()
    assert "Mission finished" in texts and "Gripper: release" in texts


def test_mission_from_ground_takes_off_first_and_skips_home_item(rig):
    c = rig.c
    f = c.frame
    home = M.MissionItem(0, M.FRAME_GLOBAL, M.NAV_WAYPOINT, current=1, x=int(f.lat0 * 1e7), y=int(f.lon0 * 1e7),
                         z=f.alt0)
    wps = _items(rig, [(M.NAV_WAYPOINT, 0, 0, 0, 0, 0), (M.NAV_WAYPOINT, 1, 0, 2.0, 0, 0)])[1:]
    c.mission.replace([home] + wps)
    assert M.is_home_placeholder(c.mission.items[0], f.alt0)
    c.set_mode(4, 4, rig.t)  # MISSION while disarmed: starts when armed
    assert c.mode == "MISSION" and not c.runner.active
    c.arm(rig.t)
    assert c.runner.active and c.in_air and c.landed_state == C.LANDED_TAKEOFF
    reached = []
    rig.step(until=lambda: (reached.extend(c.reached), c.reached.clear(), c.runner.finished)[-1], max_s=30)
    assert reached == [1]
    assert rig.alt == pytest.approx(2.0, abs=0.25)
    assert c.mode == "MISSION" and c.in_air  # holds at the last waypoint


def test_mission_pause_resume_and_set_current(rig):
    c = rig.c
    c.mission.replace(_items(rig, [(M.NAV_TAKEOFF, 0, 0, 1.0, 0, 0), (M.NAV_WAYPOINT, 3, 0, 1.0, 0, 0),
                                   (M.NAV_WAYPOINT, 3, 3, 1.0, 0, 0)]))
    c.arm(rig.t)
    c.set_mode(4, 4, rig.t)
    rig.step(until=lambda: c.mission.current == 1, max_s=20)
    c.set_mode(4, 3, rig.t)  # pause
    assert c.mode == "HOLD" and not c.runner.active
    rig.step(1.0)
    assert c.mission.current == 1
    assert c.set_mission_current(2)
    c.set_mode(4, 4, rig.t)  # resume at the current item
    rig.step(until=lambda: c.runner.finished, max_s=30)
    e = rig.core.est
    assert (e.x, e.y) == pytest.approx((3.0, 3.0), abs=0.35)
    assert not c.set_mission_current(9)


def test_mission_replaced_in_flight_holds(rig):
    c = rig.c
    c.mission.replace(_items(rig, [(M.NAV_TAKEOFF, 0, 0, 1.0, 0, 0), (M.NAV_WAYPOINT, 5, 0, 1.0, 0, 0)]))
    c.arm(rig.t)
    c.set_mode(4, 4, rig.t)
    rig.step(3.0)
    c.mission.clear()
    c.mission_changed()
    assert c.mode == "HOLD" and c.in_air


def test_commander_runs_at_250_hz_whatever_the_sample_rate():
    """Commander.update does its work (modes, failsafes, navigator) once per PERIOD_US of
    simulated time; samples in between get the last setpoint back untouched. A new clock (time
    going back) runs at once."""
    r = Rig()
    c = r.c
    calls = []
    real = c.nav.update
    c.nav.update = lambda *a, **k: calls.append(a[0]) or real(*a, **k)  # dt of each real update
    for rate_hz in (250, 500, 1000):
        calls.clear()
        dt_us = 1_000_000 // rate_hz
        t0 = r.t
        for k in range(1, rate_hz + 1):  # one second
            sp = c.update(t0 + k * dt_us, r.core.est)
            assert sp is c.nav.sp
        r.t = t0 + rate_hz * dt_us
        assert len(calls) == 250, (rate_hz, len(calls))
        assert all(d == pytest.approx(0.004) for d in calls[1:])
    n = len(calls)
    c.update(1000, r.core.est)  # a restarted simulation
    assert len(calls) == n + 1


def test_arming_after_a_finished_mission_does_not_fly_it_again(rig):
    """A mission that ended with its landing stays finished: a plain arm (still in MISSION) does not
    take off again; MISSION_START (or selecting MISSION again) does, from the first item."""
    c = rig.c
    c.replace_mission(_items(rig, [(M.NAV_TAKEOFF, 0, 0, 1.0, 0, 0), (M.NAV_LAND, 0, 0, 0.0, 0, 0)]))
    c.set_mode(4, 4, rig.t)
    c.arm(rig.t)
    assert rig.step(until=lambda: not c.armed, max_s=60)
    assert c.runner.finished and c.mode == "MISSION"
    rig.texts()
    assert c.arm(rig.t)[0] == C.ACCEPTED
    rig.step(3.0)
    assert not c.in_air and not c.runner.active and rig.alt < 0.05
    assert any("Mission already flown" in t for t in rig.texts())
    assert c.mission_start(math.nan, rig.t)[0] == C.ACCEPTED
    assert c.runner.active and c.mission.current == 0 and c.in_air
