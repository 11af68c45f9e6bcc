"""Offboard (every kind: position / velocity / acceleration, global, attitude and body rates) and
manual control (MANUAL_CONTROL, POSCTL, ALTCTL, the manual-control loss failsafe) without
processes: the math (stick mappings, the thrust mapping, attitude-target quaternions), the
closed loop on the 6-DOF test model of test_control, and the commander's handling and refusals
on the kinematic stand-in core of test_commander. The real processes: tests/test_mavsdk_session.py."""
from __future__ import annotations

import math

import pytest
from test_commander import Rig
from test_control import fly, store

from fc import commander as C
from fc import manual as MAN
from fc.airframe import Vehicle
from fc.commander import ATT_TILT_MAX_RAD, clamp_tilt
from fc.geometry import G, quat_from_euler
from fc.messages import ATT_ANGLE, ATT_RATE, Setpoint

DEG = math.pi / 180.0


# ------------------------------------------------------------------------------------------
# stick math (fc/manual.py): PX4's expo / dead zone, MANUAL_CONTROL scaling, POSCTL and ALTCTL
def test_expo_deadzone_as_px4():
    assert MAN.deadzone(0.05, 0.1) == 0.0 and MAN.deadzone(-0.1, 0.1) == 0.0
    assert MAN.deadzone(1.0, 0.1) == 1.0 and MAN.deadzone(-1.0, 0.1) == -1.0
    assert MAN.deadzone(0.55, 0.1) == pytest.approx(0.5)
    assert MAN.expo(0.5, 0.6) == pytest.approx(0.4 * 0.5 + 0.6 * 0.125)
    assert MAN.expo(2.0, 0.6) == 1.0 and MAN.expo(-3.0, 0.0) == -1.0  # clamped
    for x in (-1.0, -0.7, -0.2, 0.0, 0.3, 0.9, 1.0):  # odd and monotone
        assert MAN.expo_deadzone(-x, 0.6, 0.1) == pytest.approx(-MAN.expo_deadzone(x, 0.6, 0.1))
    xs = [k / 50 - 1 for k in range(101)]
    ys = [MAN.expo_deadzone(x, 0.6, 0.1) for x in xs]
    assert all(b >= a for a, b in zip(ys, ys[1:]))


def test_manual_control_scaling_as_px4():
    # x, y, r: / 1000; z: 0..1000 -> -1..1 (500 = centre); INT16_MAX: axis unused (centre)
    assert MAN.stick_from_mavlink(1000) == 1.0 and MAN.stick_from_mavlink(-500) == -0.5
    assert MAN.stick_from_mavlink(500, throttle=True) == 0.0
    assert MAN.stick_from_mavlink(1000, throttle=True) == 1.0 and MAN.stick_from_mavlink(0, throttle=True) == -1.0
    assert MAN.stick_from_mavlink(-1000, throttle=True) == -1.0  # (negative throttle: clamped, as PX4)
    assert MAN.stick_from_mavlink(MAN.INT16_MAX) == 0.0 and MAN.stick_from_mavlink(MAN.INT16_MAX, True) == 0.0


def _posvel(pitch, roll, thr, yaw, heading):
    return MAN.position_velocity(pitch, roll, thr, yaw, heading, 2.0, 3.0, 1.5, 45 * DEG, 0.1, 0.6, 0.6, 0.6)


def test_posctl_sticks_are_velocities_in_the_heading_frame():
    assert _posvel(0.0, 0.0, 0.0, 0.0, 0.3) == (0.0, 0.0, 0.0, 0.0)  # centred: stop (and hold)
    assert _posvel(0.05, -0.08, 0.09, 0.02, 0.0) == (0.0, 0.0, 0.0, 0.0)  # inside the dead zone
    vx, vy, vz, yr = _posvel(1.0, 0.0, 0.0, 0.0, 0.0)
    assert (vx, vy) == pytest.approx((2.0, 0.0))  # full forward stick, heading north: MPC_VEL_MANUAL north
    vx, vy, _, _ = _posvel(1.0, 0.0, 0.0, 0.0, math.pi / 2)
    assert (vx, vy) == pytest.approx((0.0, 2.0), abs=1e-12)  # heading east: forward is east
    vx, vy, _, _ = _posvel(0.0, 1.0, 0.0, 0.0, 0.0)
    assert (vx, vy) == pytest.approx((0.0, 2.0))  # right stick: to the right (east when facing north)
    vx, vy, _, _ = _posvel(1.0, 1.0, 0.0, 0.0, 0.0)
    assert math.hypot(vx, vy) == pytest.approx(2.0)  # the stick vector is limited to 1
    assert _posvel(0.0, 0.0, 1.0, 0.0, 0.0)[2] == pytest.approx(-3.0)  # full up: MPC_Z_VEL_MAX_UP (NED -)
    assert _posvel(0.0, 0.0, -1.0, 0.0, 0.0)[2] == pytest.approx(1.5)  # full down: MPC_Z_VEL_MAX_DN
    assert _posvel(0.0, 0.0, 0.0, 1.0, 0.0)[3] == pytest.approx(45 * DEG)  # yaw right: clockwise (+)
    assert 0.0 < _posvel(0.5, 0.0, 0.0, 0.0, 0.0)[0] < 0.5 * 2.0  # expo: less than linear at half stick


def test_altctl_sticks_are_tilt_exactly_at_full_stick():
    tmax = 35 * DEG
    roll, pitch = MAN.altitude_tilt(1.0, 0.0, tmax)
    assert roll == pytest.approx(0.0) and pitch == pytest.approx(-tmax)  # forward: nose down
    roll, pitch = MAN.altitude_tilt(0.0, -1.0, tmax)
    assert roll == pytest.approx(-tmax) and pitch == pytest.approx(0.0)  # left: roll left
    for f, r in ((0.7, 0.7), (1.0, 1.0), (-0.3, 0.9), (0.6, -0.8)):
        roll, pitch = MAN.altitude_tilt(f, r, tmax)
        tilt = math.acos(math.cos(roll) * math.cos(pitch))
        n = min(1.0, math.hypot(f, r))
        assert math.tan(tilt) == pytest.approx(n * math.tan(tmax), rel=1e-9)  # tilt proportional in tan
        # the thrust leans in the stick's direction (forward = -pitch, right = +roll)
        hx, hy = -math.sin(pitch) * math.cos(roll), math.sin(roll)
        assert math.atan2(hy, hx) == pytest.approx(math.atan2(r, f), abs=1e-9)


def test_clamp_tilt_keeps_direction():
    r, p, c = clamp_tilt(10 * DEG, -5 * DEG, ATT_TILT_MAX_RAD)
    assert not c and (r, p) == (10 * DEG, -5 * DEG)
    for roll, pitch in ((80 * DEG, 0.0), (0.0, -85 * DEG), (70 * DEG, 60 * DEG), (170 * DEG, 0.0)):
        r, p, c = clamp_tilt(roll, pitch, ATT_TILT_MAX_RAD)
        assert c and math.acos(math.cos(r) * math.cos(p)) == pytest.approx(ATT_TILT_MAX_RAD)
        d0 = math.atan2(math.sin(roll), -math.sin(pitch) * math.cos(roll))
        d1 = math.atan2(math.sin(r), -math.sin(p) * math.cos(r))
        assert d1 == pytest.approx(d0, abs=1e-9)


# ------------------------------------------------------------------------------------------
# the closed loop (fc.control.ControlChain on the 6-DOF test model)
@pytest.mark.parametrize("ctrl", [0, 1])
def test_thrust_maps_to_u1_through_the_thrust_range(ctrl):
    v = Vehicle()
    for t in (0.3, 0.499, 0.7):
        sp = Setpoint(att_mode=ATT_ANGLE, roll=0.0, pitch=0.0, yaw=0.0, thrust=t)
        q, ch, log = fly(ctrl, sp, 0.5)
        assert ch.ctrl.wrench.thrust == pytest.approx(t * v.thrust_max, rel=1e-9)
        assert ch.mixer.achieved.thrust == pytest.approx(t * v.thrust_max, rel=1e-6)
    sp = Setpoint(att_mode=ATT_ANGLE, thrust=1.7)  # beyond the range: the airframe's maximum
    q, ch, log = fly(ctrl, sp, 0.1)
    assert ch.mixer.achieved.thrust <= v.thrust_max + 1e-9
    # hover thrust: m g / thrust_max holds a level vehicle (PX4's MPC_THR_HOVER meaning)
    sp = Setpoint(att_mode=ATT_ANGLE, roll=0.0, pitch=0.0, yaw=0.0, thrust=v.mass * G / v.thrust_max)
    q, ch, log = fly(ctrl, sp, 3.0)
    assert abs(q.vz) < 0.05 and abs(q.z + 1.0) < 0.05


@pytest.mark.parametrize("ctrl", [0, 1])
def test_attitude_target_flies_the_attitude_with_the_users_thrust(ctrl):
    v = Vehicle()
    th = -10 * DEG
    sp = Setpoint(att_mode=ATT_ANGLE, roll=0.0, pitch=th, yaw=0.3, thrust=v.mass * G / v.thrust_max / math.cos(th))
    q, ch, log = fly(ctrl, sp, 3.0)
    assert q.pitch == pytest.approx(th, abs=0.3 * DEG) and abs(q.roll) < 0.3 * DEG
    assert q.yaw == pytest.approx(0.3, abs=2 * DEG)
    assert q.vx > 3.0 and abs(q.vz) < 0.15  # nose down accelerates forward, level flight on the given thrust


@pytest.mark.parametrize("ctrl", [0, 1])
def test_rate_target_flies_body_rates(ctrl):
    v = Vehicle()
    sp = Setpoint(att_mode=ATT_RATE, rate_p=0.0, rate_q=0.0, rate_r=0.5, thrust=v.mass * G / v.thrust_max)
    q, ch, log = fly(ctrl, sp, 3.0)
    assert q.r == pytest.approx(0.5, abs=0.06) and abs(q.p) < 0.02 and abs(q.q) < 0.02
    sp = Setpoint(att_mode=ATT_RATE, rate_p=0.3, rate_q=0.0, rate_r=0.0, thrust=v.mass * G / v.thrust_max)
    q, ch, log = fly(ctrl, sp, 0.6)
    assert q.roll == pytest.approx(0.3 * 0.6, abs=0.05)  # the roll angle is the integrated rate (no drift)


@pytest.mark.parametrize("ctrl", [0, 1])
def test_altctl_holds_altitude_and_climbs_on_the_altitude_law(ctrl):
    sp = Setpoint(att_mode=ATT_ANGLE, roll=5 * DEG, pitch=0.0, yaw=0.0, vz=0.0)
    q, ch, log = fly(ctrl, sp, 3.0)
    assert q.roll == pytest.approx(5 * DEG, abs=0.3 * DEG) and abs(q.z + 1.0) < 0.05 and q.vy > 1.5
    sp = Setpoint(att_mode=ATT_ANGLE, roll=0.0, pitch=0.0, yaw=0.0, vz=-0.5)
    q, ch, log = fly(ctrl, sp, 4.0)
    assert q.vz == pytest.approx(-0.5, abs=0.03)


@pytest.mark.parametrize("ctrl", [0, 1])
def test_acceleration_setpoints(ctrl):
    # acceleration only (PX4's offboard): the vehicle accelerates at the command, the altitude kept
    # by an az of 0 (the command is the acceleration, gravity compensated)
    q, ch, log = fly(ctrl, Setpoint(ax=1.0, ay=-0.5, az=0.0, yaw=0.0), 2.0)
    # (the PID's velocity D term, PX4's MPC_XY_VEL_D_ACC, opposes a commanded acceleration as in PX4)
    lo = 0.85 if ctrl == 0 else 0.7
    assert lo * 2.0 < q.vx < 2.05 and lo * -1.0 > q.vy > -1.05 and abs(q.vz) < 0.05
    q, ch, log = fly(ctrl, Setpoint(az=-1.0, yaw=0.0), 1.5)  # upward acceleration command
    assert -1.6 < q.vz < -1.0
    # a streamed trajectory p, v, a (a circle, 1 m at 1 rad/s): the reference is that trajectory
    # (the acceleration is the filter's lead derivative, docs/CONTROL.md), and the vehicle follows it
    w, rad = 1.0, 1.0
    sp = Setpoint(z=-1.0, yaw=0.0)
    worst = [0.0, 0.0, 0.0]

    def on_step(t, quad, ch):
        if t > 4.0:
            worst[0] = max(worst[0], math.hypot(ch.ref.x - sp.x, ch.ref.y - sp.y))
            worst[1] = max(worst[1], math.hypot(ch.ref.ax - sp.ax, ch.ref.ay - sp.ay))
            worst[2] = max(worst[2], math.hypot(quad.x - sp.x, quad.y - sp.y))
        tt = t + 0.002
        sp.x, sp.y = rad * math.cos(w * tt) - rad, rad * math.sin(w * tt)
        sp.vx, sp.vy = -rad * w * math.sin(w * tt), rad * w * math.cos(w * tt)
        sp.ax, sp.ay = -rad * w * w * math.cos(w * tt), -rad * w * w * math.sin(w * tt)
    fly(ctrl, sp, 8.0, on_step=on_step)
    assert worst[0] < 0.01 and worst[1] < 0.05 and worst[2] < 0.2  # (vehicle: the controller's lag)


def test_acceleration_feed_forward_reaches_the_reference():
    from fc.control import ReferenceGenerator
    from fc.messages import StateEstimate
    st = store()
    est = StateEstimate()
    for sp, axis in ((Setpoint(x=0.0, y=0.0, z=0.0, ax=0.7), "x"), (Setpoint(vx=0.0, vy=0.0, z=0.0, ay=-0.4), "y"),
                     (Setpoint(x=0.0, y=0.0, vz=0.0, az=0.3), "z")):
        rg = ReferenceGenerator(st)
        rg.reset(est)
        for _ in range(50):
            ref = rg.update(sp, est, 0.004)
        a = {"x": (ref.ax, 0.7), "y": (ref.ay, -0.4), "z": (ref.az, 0.3)}[axis]
        assert a[0] == pytest.approx(a[1])  # at rest on its target: the reference's own acceleration is 0
    # acceleration only: the reference is the vehicle's state, with the command as its acceleration
    rg = ReferenceGenerator(st)
    rg.reset(est)
    est.x, est.vx, est.z, est.vz = 2.0, 0.5, -1.0, -0.2
    ref = rg.update(Setpoint(ax=1.0, az=-0.5, vy=0.0), est, 0.004)
    assert (ref.x, ref.vx, ref.ax, ref.z, ref.vz, ref.az) == (2.0, 0.5, 1.0, -1.0, -0.2, -0.5)


def test_hand_back_from_user_thrust_is_bumpless():
    """Attitude target with the user's collective, then a position setpoint: no thrust step."""
    v = Vehicle()
    h = v.mass * G / v.thrust_max
    sp = Setpoint(att_mode=ATT_ANGLE, roll=0.0, pitch=0.0, yaw=0.0, thrust=h * 1.02)
    steps = []
    prev = [None]

    def on_step(t, quad, ch):
        if t >= 1.5 and sp.att_mode:
            sp.att_mode, sp.thrust = 0, math.nan
            sp.x = sp.y = sp.z = math.nan  # hold where it is
        u1 = ch.ctrl.wrench.thrust
        if prev[0] is not None and 1.45 < t < 2.5:
            steps.append(abs(u1 - prev[0]))
        prev[0] = u1
    q, ch, log = fly(0, sp, 4.0, on_step=on_step)
    assert max(steps) < 0.03  # N per step at 500 Hz (the 4 Hz output filter continues from the user's)
    assert abs(q.vz) < 0.05  # and it holds the altitude it has


@pytest.mark.parametrize("profile", ["constant", "wiggle", "steps"])
def test_identifier_runs_while_the_user_owns_the_thrust(profile):
    """The mass estimate (the identifier, ASMC_ID_EN 1) keeps learning from the user's collective:
    a payload added while the user flies is found, whatever the pilot does with the thrust (held,
    wiggled, stepped by 10 %). Eq. (20)'s gradient is idle meanwhile (no altitude reference)."""
    v = Vehicle()
    h0, h1 = 0.486 * G / v.thrust_max, 0.60 * G / v.thrust_max
    sp = Setpoint(z=-1.0, yaw=0.0)

    def on_step(t, q, ch):
        if t >= 3.0:  # the user takes the attitude and the collective
            h = h0 if t < 4.0 else h1
            sp.att_mode, sp.roll, sp.pitch = ATT_ANGLE, 0.0, 0.0
            k = {"constant": 1.0, "wiggle": 1.0 + 0.1 * math.sin(3.0 * (t - 3.0)),
                 "steps": 1.1 if (t - 3.0) % 2 < 1 else 0.92}[profile]
            sp.thrust = h * k
            assert ch.ctrl.alt.dm_hat == 0.0 or ch.ctrl.alt.adapting  # only the identifier moves m_hat
    q, ch, log = fly(0, sp, 8.0, st=store(), events=[(4.0, lambda q: setattr(q, "m", 0.60))], on_step=on_step)
    assert log[int(3.9 * 500)][3] == pytest.approx(0.486, rel=0.01)
    assert ch.ctrl.mass_hat == pytest.approx(0.60, rel=0.01)


# ------------------------------------------------------------------------------------------
# the commander: offboard kinds and refusals (STATUSTEXT, nothing changes)
class FullRig(Rig):
    """test_commander's rig with every parameter of the fc (the manual-control ones included)."""

    def __init__(self):
        from gcs_harness import KinematicCore

        from fc.commander import Commander
        from fc.registry import default_store
        super().__init__()
        self.store = default_store()
        self.core = KinematicCore(self.store)
        self.c = Commander(self.store, self.core)


@pytest.fixture
def rig():
    r = FullRig()
    r.step(0.5)
    return r


def _ob_state(c):
    ob = c.nav.offboard
    return tuple(getattr(ob, f) for f in ob.__slots__)


def test_offboard_refusals_are_said_and_change_nothing(rig):
    c = rig.c
    assert c.offboard_setpoint(rig.t, 1, 2552, 1.0, 0.0, -1.0, 0, 0, 0, 0.0, 0)
    before, refused = _ob_state(c), c.refused
    rig.texts()
    cases = [
        ((rig.t, 4, 2552, 1, 0, -1, 0, 0, 0, 0, 0), "coordinate frame 4 not supported"),
        ((rig.t, 1, 0xFFF, 0, 0, 0, 0, 0, 0, 0, 0), "uses no position, velocity or acceleration"),
        ((rig.t, 1, 0b110000000000 | 0b111111 | TM_FORCE, 0, 0, 0, 0, 0, 0, 0, 0, 1.0, 0.0, 0.0), "force"),
        ((rig.t, 1, 0x1000 | 2552, 1, 0, -1, 0, 0, 0, 0, 0), "unknown bits"),
        ((rig.t, 1, 0b110000111111, 0, 0, 0, 0, 0, 0, 0, 0, math.nan, 0.0, 0.0), "afx is NaN"),
        ((rig.t, 1, 0b110000111111, 0, 0, 0, 0, 0, 0, 0, 0, 1e6, 0.0, 0.0), "not plausible"),
    ]
    for args, text in cases:
        assert not c.offboard_setpoint(*args)
        assert any(text in t for t in rig.texts()), text
    assert _ob_state(c) == before and c.refused == refused + len(cases)


TM_FORCE = 512


def test_offboard_acceleration_and_body_frames(rig):
    c = rig.c
    c.core.est.yaw = math.pi / 2  # facing east
    # acceleration only, BODY_NED: forward = east
    assert c.offboard_setpoint(rig.t, 8, 0b110000111111, 0, 0, 0, 0, 0, 0, 0, 0, 1.0, 0.0, -0.5)
    ob = c.nav.offboard
    assert (ob.ax, ob.ay, ob.az) == pytest.approx((0.0, 1.0, -0.5), abs=1e-12)
    assert math.isnan(ob.x) and math.isnan(ob.vx) and ob.att_mode == 0
    # velocity with acceleration feed-forward, LOCAL_NED
    assert c.offboard_setpoint(rig.t, 1, 0b110000000111, 0, 0, 0, 0.5, 0, 0, 0, 0, 0.2, 0.0, 0.0)
    assert (ob.vx, ob.ax) == (0.5, 0.2) and math.isnan(ob.x)
    # MAVSDK's set_velocity_body: frame 8, velocity + yaw rate
    assert c.offboard_setpoint(rig.t, 8, 0b010111000111, 0, 0, 0, 1.0, 0.0, 0.0, 0, 0.1)
    assert (ob.vx, ob.vy) == pytest.approx((0.0, 1.0), abs=1e-12) and ob.yaw_rate == 0.1


def test_offboard_global(rig):
    c = rig.c
    f = c.frame
    lat, lon, alt = f.to_global(3.0, -2.0, -1.5)
    lat_i, lon_i = int(round(lat * 1e7)), int(round(lon * 1e7))
    assert c.offboard_global(rig.t, 6, 0b110111111000, lat_i, lon_i, 1.5, 0, 0, 0, 0, 0, 0, 0, 0)  # 1.5 m above home
    ob = c.nav.offboard
    assert (ob.x, ob.y) == pytest.approx((3.0, -2.0), abs=0.02) and ob.z == pytest.approx(c.home.z - 1.5, abs=0.02)
    assert c.offboard_global(rig.t, 5, 0b110111111000, lat_i, lon_i, alt, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ob.z == pytest.approx(-1.5, abs=0.02)
    rig.texts()
    before = _ob_state(c)
    assert not c.offboard_global(rig.t, 11, 0b110111111000, lat_i, lon_i, 1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert any("terrain" in t for t in rig.texts())
    assert not c.offboard_global(rig.t, 2, 0b110111111000, lat_i, lon_i, 1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert any("frame 2 not supported" in t for t in rig.texts())
    assert not c.offboard_global(rig.t, 5, 0b110111111000, 950_000_000, lon_i, 1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert any("out of range" in t for t in rig.texts())
    assert _ob_state(c) == before


def test_attitude_target_quaternion_handling(rig):
    c = rig.c
    ob = c.nav.offboard
    q = quat_from_euler(0.1, -0.2, 2.0)
    assert c.attitude_target(rig.t, 7, q, 0, 0, 0, 0.6)  # MAVSDK set_attitude: rates ignored
    assert (ob.roll, ob.pitch, ob.yaw) == pytest.approx((0.1, -0.2, 2.0), abs=1e-9)
    assert ob.att_mode == ATT_ANGLE and ob.thrust == 0.6 and math.isnan(ob.yaw_rate) and math.isnan(ob.x)
    qs = tuple(1.05 * k for k in q)  # a little off unit: normalised
    assert c.attitude_target(rig.t, 3, qs, 0, 0, 0.2, 0.5)  # yaw rate used with the attitude: feed-forward
    assert (ob.roll, ob.pitch, ob.yaw, ob.yaw_rate) == pytest.approx((0.1, -0.2, 2.0, 0.2), abs=1e-9)
    # rates only (MAVSDK set_attitude_rate: ATTITUDE_IGNORE)
    assert c.attitude_target(rig.t, 128, (1, 0, 0, 0), 0.1, -0.2, 0.3, 0.55)
    assert ob.att_mode == ATT_RATE and (ob.rate_p, ob.rate_q, ob.rate_r) == (0.1, -0.2, 0.3)
    # thrust_body (THRUST_BODY_SET) and the throttle ignored (the fc holds the altitude)
    assert c.attitude_target(rig.t, 7 | 32, q, 0, 0, 0, 0.0, (0.0, 0.0, -0.45))
    assert ob.thrust == pytest.approx(0.45)
    assert c.attitude_target(rig.t, 7 | 64, q, 0, 0, 0, 0.9)
    assert math.isnan(ob.thrust)
    # a tilt beyond 60 degrees is clamped (said); rates beyond MC_*RATE_MAX are clamped
    rig.texts()
    assert c.attitude_target(rig.t, 7, quat_from_euler(80 * DEG, 0.0, 0.0), 0, 0, 0, 0.5)
    assert ob.roll == pytest.approx(ATT_TILT_MAX_RAD) and any("tilt clamped" in t for t in rig.texts())
    assert c.attitude_target(rig.t, 128, (1, 0, 0, 0), 50.0, 0.0, 0.0, 0.5)
    assert ob.rate_p == pytest.approx(220 * DEG)


def test_attitude_target_refusals_change_nothing(rig):
    c = rig.c
    assert c.attitude_target(rig.t, 7, quat_from_euler(0.1, 0.0, 0.0), 0, 0, 0, 0.5)
    before, refused = _ob_state(c), c.refused
    rig.texts()
    nan = math.nan
    cases = [
        ((7, (2.0, 0.0, 0.0, 0.0), 0, 0, 0, 0.5), "norm"),
        ((7, (0.0, 0.0, 0.0, 0.0), 0, 0, 0, 0.5), "norm"),
        ((7, (nan, 0.0, 0.0, 1.0), 0, 0, 0, 0.5), "not finite"),
        ((7, (1.0, 0.0, 0.0, 0.0), 0, 0, 0, nan), "thrust is NaN"),
        ((7, (1.0, 0.0, 0.0, 0.0), 0, 0, 0, 3.0), "outside 0..1"),
        ((128, (1, 0, 0, 0), math.inf, 0, 0, 0.5), "body_roll_rate is infinite"),
        ((128 | 1, (1, 0, 0, 0), 0, 0, 0, 0.5), "neither the attitude nor the roll and pitch rates"),
        ((7 | 8, (1, 0, 0, 0), 0, 0, 0, 0.5), "unknown bits"),
        ((7 | 32, (1, 0, 0, 0), 0, 0, 0, 0.5, (0.3, 0.0, -0.5)), "x or y components"),
    ]
    for args, text in cases:
        assert not c.attitude_target(rig.t, *args)
        assert any(text in t for t in rig.texts()), text
    assert _ob_state(c) == before and c.refused == refused + len(cases)


def test_offboard_attitude_enters_offboard_and_loss_falls_back(rig):
    """OFFBOARD accepts an attitude target as its fresh setpoint; when attitude targets stop, the
    offboard-loss failsafe (COM_OF_LOSS_T) applies as to every kind."""
    c = rig.c
    q = quat_from_euler(0.0, 0.0, 0.0)
    assert c.set_mode_name("OFFBOARD")[0] == C.DENIED  # nothing yet
    c.attitude_target(rig.t, 7, q, 0, 0, 0, 0.3)
    assert c.set_mode_name("OFFBOARD")[0] == 0
    assert c.arm(rig.t)[0] == 0
    for _ in range(10):  # low thrust: stays on the ground, idle
        c.attitude_target(rig.t, 7, q, 0, 0, 0, 0.3)
        rig.step(0.05)
    assert not c.in_air and rig.sp.idle
    for _ in range(10):  # above the ground-contact thrust: the user flies
        c.attitude_target(rig.t, 7, q, 0, 0, 0, 0.6)
        rig.step(0.05)
    assert c.in_air and rig.sp.att_mode == ATT_ANGLE and rig.sp.thrust == 0.6
    rig.texts()
    rig.step(0.6)  # no more targets
    assert c.mode == "HOLD" and "Offboard setpoints lost: HOLD" in rig.texts()
    assert rig.sp.att_mode == 0


# ------------------------------------------------------------------------------------------
# the commander: manual control, POSCTL / ALTCTL, the loss failsafe
def _sticks(rig, x=0, y=0, z=500, r=0, seconds=0.0, src=(255, 190)):
    """Send MANUAL_CONTROL every 50 ms (20 Hz, MAVSDK's rate) for ``seconds``."""
    c = rig.c
    n = max(1, int(round(seconds / 0.05)))
    for _ in range(n):
        assert c.manual_control(rig.t, x, y, z, r, 0, src)
        if seconds:
            rig.step(0.05)


def test_manual_modes_selectable_disarmed_need_sticks_to_arm_and_fly(rig):
    c = rig.c
    assert c.set_mode_name("POSCTL") == (0, "") and c.mode == "POSCTL"  # disarmed: accepted (SPEC)
    assert c.set_mode(2, 0, rig.t) == (0, "") and c.mode == "ALTCTL"
    res, why = c.arm(rig.t)
    assert res == C.DENIED and "no manual control input" in why
    _sticks(rig)
    assert c.arm(rig.t)[0] == 0
    _sticks(rig, seconds=0.5)
    assert not c.in_air and rig.sp.idle  # throttle centred: stays on the ground
    _sticks(rig, z=900, seconds=1.0)  # throttle up: takes off (PX4's manual take-off)
    assert c.in_air and -c.core.est.z > 0.3
    rig.step(0.6)  # sticks stop: the manual-control loss failsafe, NAV_RCL_ACT 2 (RTL)
    assert c.mode == "RTL" and "Manual control lost: RTL" in rig.texts()
    # armed in the air without sticks: POSCTL refused
    res, why = c.set_mode_name("POSCTL")
    assert res == C.DENIED and "no manual control input" in why and c.mode == "RTL"
    _sticks(rig)
    assert c.set_mode_name("POSCTL")[0] == 0 and c.mode == "POSCTL"


@pytest.mark.parametrize("act, mode", [(1, "HOLD"), (3, "LAND"), (0, "HOLD")])
def test_manual_loss_actions(rig, act, mode):
    c = rig.c
    c.store.set("NAV_RCL_ACT", act)
    c.set_mode_name("POSCTL")
    _sticks(rig)
    c.arm(rig.t)
    _sticks(rig, z=1000, seconds=1.0)
    assert c.in_air
    _sticks(rig, seconds=0.3)
    rig.texts()
    rig.step(0.3)
    assert c.mode == "POSCTL"  # within COM_RC_LOSS_T (0.5 s): still flying on the last sticks
    rig.step(0.4)
    assert c.mode == mode and any(t.startswith("Manual control lost") for t in rig.texts())


def test_posctl_stick_forward_moves_centred_stops_and_holds(rig):
    c = rig.c
    c.set_mode_name("POSCTL")
    _sticks(rig)
    c.arm(rig.t)
    _sticks(rig, z=1000, seconds=0.6)
    _sticks(rig, seconds=1.0)
    e = c.core.est
    x0, y0 = e.x, e.y
    _sticks(rig, x=1000, seconds=2.0)  # forward (heading north)
    assert e.vx > 1.5 and e.x - x0 > 2.0 and abs(e.y - y0) < 0.05
    _sticks(rig, seconds=2.0)  # centred: stops
    x1 = e.x
    _sticks(rig, seconds=2.0)
    assert abs(e.vx) < 0.05 and abs(e.x - x1) < 0.1  # and holds
    assert rig.sp.vx == 0.0 and math.isnan(rig.sp.x)


def test_manual_control_refusals_and_com_rc_in_mode(rig):
    c = rig.c
    m = c.nav.sticks
    _sticks(rig, x=300)
    before = (m.pitch, m.roll, m.yaw, m.throttle, m.time_us, m.source)
    rig.texts()
    refused = c.refused
    for args in ((1001, 0, 500, 0), (0, -2000, 500, 0), (0, 0, 5000, 0), (0, 0, 500, -32768)):
        assert not c.manual_control(rig.t + 1000, *args, 0, (255, 190))
        assert any("MANUAL_CONTROL refused" in t for t in rig.texts())
    assert (m.pitch, m.roll, m.yaw, m.throttle, m.time_us, m.source) == before and c.refused == refused + 4
    # INT16_MAX: the axis is not used (centre)
    assert c.manual_control(rig.t, MAN.INT16_MAX, 0, MAN.INT16_MAX, 0, 0, (255, 190))
    assert m.pitch == 0.0 and m.throttle == 0.0
    # COM_RC_IN_MODE 3 (default): the first source is kept while it is fresh
    assert not c.manual_control(rig.t, 500, 0, 500, 0, 0, (254, 1))
    assert m.source == (255, 190)
    c.store.set("COM_RC_IN_MODE", 2)  # any source
    assert c.manual_control(rig.t, 500, 0, 500, 0, 0, (254, 1)) and m.pitch == 0.5
    for mode in (0, 4):  # RC only / disabled: ignored, said
        c.store.set("COM_RC_IN_MODE", mode)
        rig.step(5.1)
        assert not c.manual_control(rig.t, 100, 0, 500, 0, 0, (254, 1))
        assert any("COM_RC_IN_MODE" in t for t in rig.texts())
    c.set_mode_name("POSCTL")
    assert "COM_RC_IN_MODE 4" in c.arm(rig.t)[1]


def test_set_attitude_target_thrust_body_extension_is_read():
    """pymavlink 2.4.50's common dialect lacks SET_ATTITUDE_TARGET.thrust_body (a MAVLink 2
    extension): the link reads it from the frame, and a frame without it gives zeros."""
    import struct

    from pymavlink.dialects.v20 import common as ML
    from pymavlink.generator.mavcrc import x25crc

    from fc.links.gcs.services import _thrust_body
    mav = ML.MAVLink(None, srcSystem=245, srcComponent=190)
    m = mav.set_attitude_target_encode(0, 1, 1, 7 | 32, [1, 0, 0, 0], 0, 0, 0, 0.5)
    b = bytearray(m.pack(mav))
    assert _thrust_body(mav.decode(bytearray(b))) == (0.0, 0.0, 0.0)
    payload = bytes(b[10:-2])
    full = payload + bytes(39 - len(payload)) + struct.pack("<3f", 0.0, 0.0, -0.45)
    hdr = bytearray(b[:10])
    hdr[1] = len(full)
    crc = x25crc(bytes(hdr[1:]) + full)
    crc.accumulate(bytes([ML.MAVLink_set_attitude_target_message.crc_extra]))
    m3 = mav.decode(bytearray(bytes(hdr) + full + struct.pack("<H", crc.crc)))
    assert m3.thrust == 0.5 and _thrust_body(m3) == pytest.approx((0.0, 0.0, -0.45))


def test_altctl_sticks_give_tilt_and_climb_rate(rig):
    c = rig.c
    c.set_mode_name("ALTCTL")
    _sticks(rig)
    c.arm(rig.t)
    _sticks(rig, z=1000, seconds=0.6)  # take off
    assert c.in_air
    _sticks(rig, x=1000, y=0, z=500, seconds=0.2)  # full forward, throttle centred
    sp = rig.sp
    tmax = math.radians(c.store.get("MPC_MAN_TILT_MAX"))
    assert sp.att_mode == ATT_ANGLE and math.isnan(sp.thrust)  # the altitude law keeps the collective
    assert sp.pitch == pytest.approx(-tmax) and sp.roll == pytest.approx(0.0) and sp.vz == 0.0
    _sticks(rig, x=0, y=-1000, z=0, seconds=0.2)  # full left, throttle down
    assert sp.roll == pytest.approx(-tmax) and sp.vz == pytest.approx(c.store.get("MPC_Z_VEL_MAX_DN"))
    _sticks(rig, seconds=0.2)
    assert (sp.roll, sp.pitch, sp.vz) == (0.0, 0.0, 0.0) and math.isnan(sp.z)
