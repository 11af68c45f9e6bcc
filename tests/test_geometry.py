"""fc.geometry: constants, angle wraps, rotations, the geodetic projection; and that the inlined
copies in hot loops (estimator, observers, controllers, simulated sensors) and the simulator's GPS
agree with it."""
from __future__ import annotations

import math
import random
import subprocess
import sys

import numpy as np
import pytest

from fc import geometry as geo
from fc.geometry import (
    DEFAULT_ORIGIN,
    G,
    LocalFrame,
    body_to_ned,
    euler_from_quat,
    ned_to_body,
    quat_from_euler,
    roll_pitch_from_accel,
    tilt_from_quat,
    wrap_180,
    wrap_pi,
)

PI = math.pi
RNG = random.Random(7)


def _angles(n=2000, span=20.0):
    special = [0.0, -0.0, PI, -PI, 2 * PI, -2 * PI, 3 * PI, -3 * PI, PI - 1e-15, -PI + 1e-15,
               math.nextafter(PI, 4.0), math.nextafter(-PI, -4.0), 1e6, -1e6, 1e300]
    return special + [RNG.uniform(-span, span) for _ in range(n)]


# -- constants -----------------------------------------------------------------------------------
def test_constants_have_one_home():
    from fc import airframe
    from fc.links import hil
    from sim_bridge import sensors
    from sim_bridge.scenario import Home

    assert G == 9.8 and airframe.G is G  # the paper's Table I value: every flight depends on it
    assert geo.G0 == 9.80665 and sensors.ACCEL_RANGE == 16 * geo.G0
    assert geo.EARTH_RADIUS_M == 6378137.0 == sensors.EARTH_RADIUS_M == hil.EARTH_RADIUS_M
    assert hil.DEFAULT_ORIGIN == DEFAULT_ORIGIN == (Home().lat_deg, Home().lon_deg, Home().alt_m)
    s = sensors.SensorSuite()
    assert (s.home_lat, s.home_lon, s.home_alt_m) == DEFAULT_ORIGIN


def test_importing_geometry_loads_nothing_else():
    code = ("import sys, fc.geometry; print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('fc', 'numpy', 'pymavlink', 'sim_bridge', 'mavlink_tools')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['fc', 'fc.geometry']"


# -- wraps ---------------------------------------------------------------------------------------
def test_wrap_pi_one_range_exact():
    for a in _angles():
        w = wrap_pi(a)
        assert -PI < w <= PI, a
        if abs(a) > 1e6:
            continue  # (exact modulo the float 2 pi, which is not 2 pi: the sine differs)
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a),
                                                                                       abs_tol=1e-9), a
        if -PI < a <= PI:
            assert w == a  # exact inside the range
    assert wrap_pi(PI) == PI and wrap_pi(-PI) == PI and wrap_pi(3 * PI) == PI
    assert wrap_pi(-PI + 1e-12) == -PI + 1e-12
    for bad in (math.nan, math.inf, -math.inf):
        assert math.isnan(wrap_pi(bad))


def test_wrap_180():
    for d in [180.0, -180.0, 540.0, -540.0, 0.0, 359.9, -359.9, 1e9] + [RNG.uniform(-1000, 1000) for _ in range(2000)]:
        w = wrap_180(d)
        assert -180.0 < w <= 180.0, d
        assert math.isclose(math.remainder(w - d, 360.0), 0.0, abs_tol=1e-6), d
    assert wrap_180(-180.0) == 180.0 and wrap_180(179.5 + 1.0) == -179.5
    assert math.isnan(wrap_180(math.inf))


def test_numpy_wrap_of_the_tools_agrees():
    from mavlink_tools.plot import wrap_pi_array

    a = np.array([x for x in _angles(span=50.0) if abs(x) <= 1e6])  # (1e300: beyond an array formula)
    w = wrap_pi_array(a)
    ref = np.array([wrap_pi(x) for x in a])
    assert np.all(w > -PI) and np.all(w <= PI)
    d = np.abs(w - ref)
    assert np.all(np.minimum(d, 2 * PI - d) < 1e-9)
    assert wrap_pi_array(np.array([PI, -PI]))[0] == PI and wrap_pi_array(np.array([-PI]))[0] == PI


# -- rotations -----------------------------------------------------------------------------------
def _rot(roll, pitch, yaw):
    """Rz(yaw) Ry(pitch) Rx(roll), built from the elementary rotations (an independent reference)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def test_quaternion_euler_rotation_agree():
    for _ in range(500):
        r, p, y = RNG.uniform(-PI, PI), RNG.uniform(-1.5, 1.5), RNG.uniform(-PI, PI)
        q = quat_from_euler(r, p, y)
        assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
        assert euler_from_quat(*q) == pytest.approx((r, p, y), abs=1e-9)
        r3, _, y3 = euler_from_quat(*(3.0 * c for c in q))
        assert (r3, y3) == pytest.approx((r, y), abs=1e-9)  # roll and yaw: any norm
        R = _rot(r, p, y)
        v = np.array([RNG.uniform(-5, 5) for _ in range(3)])
        assert body_to_ned(*q, *v) == pytest.approx(tuple(R @ v), abs=1e-12)
        assert ned_to_body(*q, *v) == pytest.approx(tuple(R.T @ v), abs=1e-12)
        assert tilt_from_quat(*q) == pytest.approx(math.acos(math.cos(r) * math.cos(p)), abs=1e-7)
    assert euler_from_quat(1.0, 0.0, 0.0, 0.0) == (0.0, 0.0, 0.0)
    assert tilt_from_quat(*quat_from_euler(1e-9, 0.0, 2.0)) == pytest.approx(1e-9, rel=1e-6)  # acos would give 0


def test_roll_pitch_from_accel_inverts_the_thrust_direction():
    """The thrust (along -z body) of the returned attitude, scaled to give the vertical specific force
    gz, has the asked horizontal NED components."""
    for _ in range(500):
        ax, ay, gz, yaw = RNG.uniform(-5, 5), RNG.uniform(-5, 5), RNG.uniform(3.0, 15.0), RNG.uniform(-PI, PI)
        roll, pitch = roll_pitch_from_accel(ax, ay, gz, yaw)
        tn, te, td = body_to_ned(*quat_from_euler(roll, pitch, yaw), 0.0, 0.0, -1.0)
        k = gz / -td  # thrust per mass
        assert (k * tn, k * te) == pytest.approx((ax, ay), abs=1e-9)


# -- geodetic <-> NED ------------------------------------------------------------------------------
ORIGINS = [DEFAULT_ORIGIN, (-33.9, 151.2, 5.0), (0.0, 0.0, 0.0), (0.0, 179.9995, 10.0), (12.0, -179.9998, 0.0),
           (89.9, 45.0, 100.0), (-89.5, -100.0, 2800.0)]


@pytest.mark.parametrize("origin", ORIGINS)
def test_projection_round_trip(origin):
    f = LocalFrame(*origin)
    for _ in range(300):
        p = (RNG.uniform(-2000, 2000), RNG.uniform(-2000, 2000), RNG.uniform(-300, 10))
        lat, lon, alt = f.to_global(*p)
        assert -180.0 < lon <= 180.0
        assert f.to_local(lat, lon, alt) == pytest.approx(p, abs=1e-6)
        assert (lat, lon, alt) == geo.geodetic_from_ned(*p, *origin)
    assert f.to_local(*origin) == (0.0, 0.0, 0.0)


def test_projection_across_the_antimeridian():
    f = LocalFrame(0.0, 179.9999, 0.0)
    lat, lon, _ = f.to_global(0.0, 22.26, 0.0)  # 0.0002 deg east: beyond 180
    assert lon == pytest.approx(-179.9999, abs=1e-6)
    assert f.to_local(lat, lon, 0.0)[1] == pytest.approx(22.26, abs=1e-6)
    assert geo.ned_from_geodetic(0.0, 179.9999, 0.0, 0.0, -179.9999, 0.0)[1] == pytest.approx(-22.26, abs=0.01)


def test_mission_uses_the_one_frame():
    from fc import mission

    assert mission.LocalFrame is LocalFrame


@pytest.mark.parametrize("origin", ORIGINS)
def test_simulated_gps_is_undone_by_the_fc(origin):
    """sim_bridge's GPS of a NED point, read back by the fc's frame (as fc.estimation does), gives the
    point to < 1 mm; through the HIL_GPS wire (degE7, mm) to the wire's resolution. Ground truth
    (HIL_STATE_QUATERNION) uses the same projection."""
    from fc.links import hil
    from sim_bridge.sensors import NoiseConfig, SensorRates, SensorSuite

    suite = SensorSuite(NoiseConfig(gps_pos=0.0, gps_vel=0.0), home_lat=origin[0], home_lon=origin[1],
                        home_alt_m=origin[2], rates=SensorRates(gps_hz=1e6))
    fc_frame = LocalFrame(*origin)

    class P:
        vx = vy = vz = 0.0

    deg_e7_m = math.radians(1e-7) * geo.EARTH_RADIUS_M  # 1.1 cm of latitude
    for k in range(200):
        P.x, P.y, P.z = RNG.uniform(-1000, 1000), RNG.uniform(-1000, 1000), RNG.uniform(-100, 0)
        g = suite.gps(P, k)
        assert fc_frame.to_local(g.lat_deg, g.lon_deg, g.alt_m) == pytest.approx((P.x, P.y, P.z), abs=1e-3)
        lat, lon, alt = hil.ned_to_geodetic(P.x, P.y, P.z, origin)
        assert (lat, lon, alt) == (g.lat_deg, g.lon_deg, g.alt_m)
        w = hil.msg_to_gps(hil.Codec(0, 0).feed(hil.Codec(1, 51).encode_gps(g), True)[0])
        n, e, d = fc_frame.to_local(w.lat_deg, w.lon_deg, w.alt_m)
        c = max(math.cos(math.radians(origin[0])), 1e-9)
        assert abs(n - P.x) <= 0.51 * deg_e7_m + 1e-6 and abs(e - P.y) <= 0.51 * deg_e7_m * c + 1e-6
        assert abs(d - P.z) <= 0.0005 + 1e-9


# -- the inlined copies in hot loops agree with the reference functions --------------------------
def test_estimator_euler_is_euler_from_quat():
    from fc.airframe import Vehicle
    from fc.estimation import PARAMS, Estimator
    from fc.messages import FIELDS_ACCEL, FIELDS_GYRO, FIELDS_MAG, SensorSample, Wrench
    from fc.params import ParamStore

    est = Estimator(Vehicle(), ParamStore(PARAMS))
    rng = random.Random(3)
    for k in range(3000):
        s = SensorSample(time_us=k * 2000, ax=rng.gauss(0, 0.3), ay=rng.gauss(0, 0.3), az=-G + rng.gauss(0, 0.3),
                         gx=0.5 * math.sin(k * 0.01), gy=0.3 * math.cos(k * 0.013), gz=0.8,
                         mx=0.21, my=0.0, mz=0.42, fields_updated=FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG)
        e = est.update(s, 0.002, Wrench(), 0.486)
        if k > 300:
            assert (e.roll, e.pitch, e.yaw) == euler_from_quat(*est.quaternion)
            assert -PI <= e.yaw <= PI


def test_observer_wrap_is_wrap_pi():
    from fc.estimation import SuperTwistingObserver

    for a in [PI, -PI, 3 * PI - 1e-9, -3 * PI + 1e-9, 0.0] + [RNG.uniform(-3 * PI, 3 * PI) for _ in range(500)]:
        o = SuperTwistingObserver(1.0, 1.0, x1=0.0, wrap=True)
        assert o.update(a, 0.0, 0.002) == wrap_pi(a), a  # (an error of two wrapped angles: within 2 pi)


def test_controller_yaw_wraps_are_wrap_pi():
    from fc.airframe import Vehicle
    from fc.control import PARAMS, AttitudeSmc
    from fc.messages import StateEstimate
    from fc.params import ParamStore

    att = AttitudeSmc(Vehicle(), ParamStore(PARAMS))
    for d in [PI, -PI, 3 * PI, 0.5, -2.0] + [RNG.uniform(-10, 10) for _ in range(300)]:
        att.update(StateEstimate(yaw=0.0), 0.0, 0.0, -d, 0.0, 0.0, 0.0, 0.002)
        assert att.e_yaw == wrap_pi(d)


def test_refgen_yaw_reference_is_wrapped_to_one_range():
    from fc.control import PARAMS, ReferenceGenerator
    from fc.messages import Setpoint, StateEstimate
    from fc.params import ParamStore

    g = ReferenceGenerator(ParamStore(PARAMS))
    est = StateEstimate(z=-1.0, yaw=3.0)
    g.reset(est)
    for k in range(4000):  # turn through +-pi several times
        ref = g.update(Setpoint(x=0.0, y=0.0, z=-1.0, yaw=wrap_pi(3.0 + 0.004 * k)), est, 0.002)
        assert -PI < ref.yaw <= PI


def test_asmc_and_pid_tilt_commands_are_accel_to_attitude():
    from fc.airframe import Vehicle
    from fc.control import PARAMS, AsmcController, PidController, accel_to_attitude
    from fc.messages import Reference, StateEstimate
    from fc.params import ParamStore

    for _ in range(200):
        yaw = RNG.uniform(-PI, PI)
        est = StateEstimate(x=0.0, y=0.0, z=-1.0, yaw=yaw)
        ref = Reference(x=RNG.uniform(-3, 3), y=RNG.uniform(-3, 3), z=-1.0, ax=RNG.uniform(-8, 8),
                        ay=RNG.uniform(-8, 8), yaw=yaw)
        c = AsmcController(Vehicle(), ParamStore(PARAMS))
        c.reset(est)
        c.update(est, ref, 0.002)
        assert (c.roll_c, c.pitch_c, c.tilt_limited) == accel_to_attitude(c.acc_sp_x, c.acc_sp_y, c.alt.w, yaw,
                                                                          math.tan(c.tilt_max))
        # the PID at its first step with the estimate on the reference: a_sp = the feed-forward
        pid = PidController(Vehicle(), ParamStore(PARAMS))
        est_on_ref = StateEstimate(x=ref.x, y=ref.y, z=-1.0, yaw=yaw)
        pid.reset(est_on_ref)
        pid.update(est_on_ref, ref, 0.002)
        r, p, _ = accel_to_attitude(ref.ax, ref.ay, G, yaw, math.tan(pid.tilt_max))
        assert (pid.roll_d, pid.pitch_d) == pytest.approx((r, p), abs=1e-15)


def test_simulated_imu_rotation_is_ned_to_body():
    from fc.airframe import Vehicle
    from fc.messages import SensorSample
    from sim_bridge.dynamics import Plant
    from sim_bridge.sensors import MAG_NED_GAUSS, NoiseConfig, SensorRates, SensorSuite

    suite = SensorSuite(NoiseConfig(accel=0.0, gyro=0.0, mag=0.0, baro_alt=0.0, gps_pos=0.0, gps_vel=0.0),
                        rates=SensorRates(mag_hz=1e6))
    pl = Plant(Vehicle())
    for k in range(100):
        pl.qw, pl.qx, pl.qy, pl.qz = quat_from_euler(RNG.uniform(-1, 1), RNG.uniform(-1, 1), RNG.uniform(-PI, PI))
        pl.accel_ned[:] = [RNG.uniform(-3, 3) for _ in range(3)]
        s = suite.sample(pl, k * 1000, SensorSample())
        q = (pl.qw, pl.qx, pl.qy, pl.qz)
        a = pl.accel_ned
        assert (s.ax, s.ay, s.az) == pytest.approx(ned_to_body(*q, a[0], a[1], a[2] - G), abs=1e-12)
        assert (s.mx, s.my, s.mz) == pytest.approx(ned_to_body(*q, *MAG_NED_GAUSS), abs=1e-12)
