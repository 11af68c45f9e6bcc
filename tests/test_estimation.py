"""fc.estimation: super-twisting observer, attitude filter, altitude and horizontal fusion.

Everything runs on a synthetic truth generated here (no simulator, no processes): smooth
kinematics -- on the ground, climb, hover, then roll/pitch bumps with a 90 deg yaw turn -- from which
the specific force, gyro, magnetometer, barometer (50 Hz) and GPS (10 Hz) are derived with seeded
noise and biases, plus the wrench a quadrotor would need for it.
"""
from __future__ import annotations

import math
import random
import sys
import time

import pytest

from fc import geometry as geo
from fc.airframe import Vehicle
from fc.estimation import PARAMS, Estimator, SuperTwistingObserver, levant_gains
from fc.geometry import G, euler_from_quat, heading_from_mag, quat_from_euler, tilt_from_accel, wrap_pi
from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    GpsSample,
    SensorSample,
    StateEstimate,
    Wrench,
)
from fc.params import ParamStore

MAG_NED = (0.21, 0.0, 0.42)
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
DT = 0.002


# ---------------------------------------------------------------------------------------------
# synthetic truth
# ---------------------------------------------------------------------------------------------
def _minjerk(t, t0, t1):
    if t <= t0:
        return 0.0, 0.0, 0.0
    if t >= t1:
        return 1.0, 0.0, 0.0
    T = t1 - t0
    s = (t - t0) / T
    return (10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4) / T,
            (60 * s - 180 * s**2 + 120 * s**3) / T**2)


def _bump(t, t0, t1, amp):
    """amp sin^3 over one period on [t0, t1]: angle, rate, acceleration (smooth, zero net)."""
    if t <= t0 or t >= t1:
        return 0.0, 0.0, 0.0
    w = 2 * math.pi / (t1 - t0)
    s, c = math.sin(w * (t - t0)), math.cos(w * (t - t0))
    return amp * s**3, 3 * amp * w * s * s * c, amp * w * w * (6 * s * c * c - 3 * s**3)


def default_profile(t):
    """(roll, pitch, yaw, z_up) each as (value, d/dt, d2/dt2)."""
    y0, dy = math.radians(30.0), math.radians(90.0)
    ys = _minjerk(t, 8.0, 16.0)
    zs = _minjerk(t, 3.0, 5.0)
    return (_bump(t, 8.0, 12.0, math.radians(15.0)), _bump(t, 12.0, 16.0, math.radians(-12.0)),
            (y0 + dy * ys[0], dy * ys[1], dy * ys[2]), (2.0 * zs[0], 2.0 * zs[1], 2.0 * zs[2]))


class Truth:
    """Kinematic truth + sensors. ``run()`` yields (t, sample, gps_or_None, wrench, truth_dict)."""

    def __init__(self, T=20.0, seed=1, noise=True, profile=default_profile, t_ground=3.0,
                 vehicle=None, acc_n=0.05, gyro_n=0.003, mag_n=0.005, baro_n=0.05, gps_p=0.3, gps_v=0.1,
                 gyro_bias=(0.01, -0.02, 0.015), acc_bias=(0.0, 0.0, 0.05), baro_hz=50, mag_hz=100,
                 gps_hz=10):
        self.v = vehicle or Vehicle()
        self.n = int(round(T / DT))
        self.rng = random.Random(seed)
        k = 1.0 if noise else 0.0
        self.acc_n, self.gyro_n, self.mag_n = k * acc_n, k * gyro_n, k * mag_n
        self.baro_n, self.gps_p, self.gps_v = k * baro_n, k * gps_p, k * gps_v
        self.gb = tuple(k * b for b in gyro_bias)
        self.ab = tuple(k * b for b in acc_bias)
        self.profile = profile
        self.t_ground = t_ground
        self.baro_every = round(1.0 / (baro_hz * DT))
        self.mag_every = round(1.0 / (mag_hz * DT))
        self.gps_every = round(1.0 / (gps_hz * DT))

    def run(self):
        v, gauss = self.v, self.rng.gauss
        x = y = vx = vy = 0.0
        prev = None
        tau_f = [0.0, 0.0, 0.0, 0.0]  # what the estimator's motor-lag filter will hold
        lag = (v.motor_tau + DT) / DT
        for k in range(self.n):
            t = k * DT
            (ph, dph, _), (th, dth, _), (ps, dps, _), (z, dz, ddz) = self.profile(t)
            cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
            p = dph - dps * sth  # body rates from ZYX Euler rates
            q = dth * cph + dps * cth * sph
            r = -dth * sph + dps * cth * cph
            q0, q1, q2, q3 = quat_from_euler(ph, th, ps)
            R = ((q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)),
                 (2 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 - q0 * q1)),
                 (2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3))
            if t < self.t_ground:  # standing: the ground carries the weight
                thrust, fw = 0.0, (0.0, 0.0, -G)
            else:  # thrust along -z body gives the profile's vertical acceleration
                thrust = v.mass * (G + ddz) / R[2][2]
                a = thrust / v.mass
                fw = (-R[0][2] * a, -R[1][2] * a, -R[2][2] * a)
            fb = [R[0][i] * fw[0] + R[1][i] * fw[1] + R[2][i] * fw[2] for i in range(3)]
            mb = [R[0][i] * MAG_NED[0] + R[1][i] * MAG_NED[1] + R[2][i] * MAG_NED[2] for i in range(3)]
            dp, dq, dr = (0.0, 0.0, 0.0) if prev is None else ((p - prev[0]) / DT, (q - prev[1]) / DT,
                                                               (r - prev[2]) / DT)
            prev = (p, q, r)
            tau = (thrust, v.Ixx * dp - (v.Iyy - v.Izz) * q * r, v.Iyy * dq - (v.Izz - v.Ixx) * p * r,
                   v.Izz * dr - (v.Ixx - v.Iyy) * p * q)
            cmd = [tau_f[i] + (tau[i] - tau_f[i]) * lag for i in range(4)]  # inverse of the lag filter
            tau_f = list(tau)
            s = SensorSample(time_us=round(t * 1e6))
            s.ax, s.ay, s.az = (fb[i] + self.ab[i] + self.acc_n * gauss(0, 1) for i in range(3))
            s.gx, s.gy, s.gz = (w + self.gb[i] + self.gyro_n * gauss(0, 1) for i, w in enumerate((p, q, r)))
            fu = FIELDS_ACCEL | FIELDS_GYRO
            if k % self.mag_every == 0:
                s.mx, s.my, s.mz = (m + self.mag_n * gauss(0, 1) for m in mb)
                fu |= FIELDS_MAG
            if k % self.baro_every == 0:
                s.pressure_alt_m = ALT0 + z + self.baro_n * gauss(0, 1)
                fu |= FIELDS_BARO
            s.fields_updated = fu
            gps = None
            if k % self.gps_every == 0:
                lat, lon, alt = geo.geodetic_from_ned(x + self.gps_p * gauss(0, 1), y + self.gps_p * gauss(0, 1),
                                                      -z, LAT0, LON0, ALT0)
                gps = GpsSample(time_us=s.time_us, lat_deg=lat, lon_deg=lon, alt_m=alt,
                                vn=vx + self.gps_v * gauss(0, 1), ve=vy + self.gps_v * gauss(0, 1), vd=-dz,
                                eph_m=max(self.gps_p, 0.05), epv_m=max(self.gps_p, 0.05))
            truth = dict(t=t, roll=ph, pitch=th, yaw=ps, droll=dph, dpitch=dth, dyaw=dps, p=p, q=q, r=r,
                         x=x, y=y, z=-z, vx=vx, vy=vy, vz=-dz)
            yield t, s, gps, Wrench(*cmd), truth
            an, ae = (fw[0], fw[1]) if t >= self.t_ground else (0.0, 0.0)
            x += (vx + 0.5 * an * DT) * DT
            y += (vy + 0.5 * ae * DT) * DT
            vx += an * DT
            vy += ae * DT


def make(params=None, vehicle=None):
    store = ParamStore(PARAMS)
    for k, v in (params or {}).items():
        store.set(k, v)
    return Estimator(vehicle or Vehicle(), store), store


def fly(truth: Truth, est: Estimator, t_from=1.0, hook=None):
    """Run the estimator over the truth; returns max |error| per quantity after t_from (and rms)."""
    mx: dict[str, float] = {}
    sq: dict[str, float] = {}
    n = 0
    for t, s, gps, w, tr in truth.run():
        if hook is not None:
            hook(t, s, gps, w)
        e = est.update(s, DT, w, truth.v.mass)
        if gps is not None:
            est.update_gps(gps)
        if t < t_from:
            continue
        o = est.obs_rates
        errs = (("roll", wrap_pi(e.roll - tr["roll"])), ("pitch", e.pitch - tr["pitch"]),
                ("yaw", wrap_pi(e.yaw - tr["yaw"])), ("z", e.z - tr["z"]), ("vz", e.vz - tr["vz"]),
                ("x", e.x - tr["x"]), ("y", e.y - tr["y"]), ("vx", e.vx - tr["vx"]), ("vy", e.vy - tr["vy"]),
                ("p", e.p - tr["p"]), ("q", e.q - tr["q"]), ("r", e.r - tr["r"]),
                ("droll", o[0] - tr["droll"]), ("dpitch", o[1] - tr["dpitch"]), ("dyaw", o[2] - tr["dyaw"]))
        for k, v in errs:
            if abs(v) > mx.get(k, 0.0):
                mx[k] = abs(v)
            sq[k] = sq.get(k, 0.0) + v * v
        n += 1
    rms = {k: math.sqrt(v / n) for k, v in sq.items()}
    return mx, rms


DEG = math.radians(1.0)


# ---------------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------------
def test_params_are_well_formed():
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    for p in PARAMS:
        assert 1 <= len(p.name) <= 16, p.name
        assert p.min <= p.default <= p.max
        assert p.doc, p.name
    store = ParamStore(PARAMS)
    for n in ("ATT_W_ACC", "ATT_W_MAG", "ATT_W_GYRO_BIAS", "STO_Z_ALPHA", "STO_Z_BETA", "STO_A_ALPHA",
              "STO_A_BETA", "EKF_GPS_P_NOISE"):
        assert n in store


def test_default_gains_follow_levant_rule():
    d = {p.name: p.default for p in PARAMS}
    for a, b in (("STO_Z_ALPHA", "STO_Z_BETA"), ("STO_ZM_ALPHA", "STO_ZM_BETA"),
                 ("STO_A_ALPHA", "STO_A_BETA"), ("STO_Y_ALPHA", "STO_Y_BETA")):
        f_plus = d[b] / 1.1
        assert d[a] == pytest.approx(1.5 * math.sqrt(f_plus), rel=0.01)


# ---------------------------------------------------------------------------------------------
# super-twisting observer alone
# ---------------------------------------------------------------------------------------------
def test_levant_gains():
    assert levant_gains(4.0) == pytest.approx((3.0, 4.4))
    with pytest.raises(ValueError):
        levant_gains(0.0)
    with pytest.raises(ValueError):
        SuperTwistingObserver(-1.0, 1.0)


def test_sto_finite_time_on_known_second_order_system():
    """x'' = -4 x + xi(t), model f = -4 x1_meas, |xi| <= 0.8 unknown: from a 1 m / 1 m/s error the
    observer reaches its discrete boundary layer in finite time (about 2 s here) and stays there."""
    f_plus = 2.0  # bounds F = xi (0.8) with margin; the model uses the measured x1, so no other term
    o = SuperTwistingObserver(*levant_gains(f_plus), x1=1.0, x2=-1.0)
    x, v, dt = 0.0, 0.5, 1e-3
    t_in = None
    for k in range(int(5.0 / dt)):
        t = k * dt
        xi = 0.8 * math.sin(3.0 * t) * math.cos(0.7 * t)
        o.update(x, -4.0 * x, dt)
        # truth, semi-implicit Euler at the same step
        v += (-4.0 * x + xi) * dt
        x += v * dt
        inside = abs(o.x1 - x) < 1e-3 and abs(o.x2 - v) < 0.02
        if inside and t_in is None:
            t_in = t
        elif not inside:
            t_in = None
    assert t_in is not None and t_in < 2.5


def test_sto_noise_free_accuracy_is_the_discrete_boundary_layer():
    """Exact model: after convergence |x1 err| = O(beta dt^2), |x2 err| = O(beta dt)."""
    alpha, beta = levant_gains(1.0)
    o = SuperTwistingObserver(alpha, beta, x1=0.2)
    dt = 0.002
    e1 = e2 = 0.0
    for k in range(int(6.0 / dt)):
        t = k * dt
        o.update(math.sin(t), -math.sin(t + dt), dt)  # f at the end of the step: exact Euler input
        if t > 3.0:
            e1 = max(e1, abs(o.x1 - math.sin(t + dt)))
            e2 = max(e2, abs(o.x2 - math.cos(t + dt)))
    assert e1 < 20 * beta * dt * dt
    assert e2 < 4 * beta * dt


def test_sto_update_equals_correct_then_predict():
    a = SuperTwistingObserver(1.2, 0.7, x1=0.3)
    b = SuperTwistingObserver(1.2, 0.7, x1=0.3)
    for k in range(500):
        y, f = math.sin(0.01 * k), 0.1 * math.cos(0.02 * k)
        a.update(y, f, 0.002)
        b.correct(y, 0.002)
        b.predict(f, 0.002)
        assert a.x1 == pytest.approx(b.x1, abs=1e-15) and a.x2 == pytest.approx(b.x2, abs=1e-15)


def test_sto_multirate_hold_expires():
    o = SuperTwistingObserver(1.0, 1.0)
    o.correct(1.0, 0.02)
    for _ in range(10):
        o.predict(0.0, 0.002)
    x2 = o.x2
    for _ in range(50):  # no new measurement: open loop on f (= 0), no stale injection
        o.predict(0.0, 0.002)
    assert o.x2 == x2


def test_sto_angle_wrap():
    o = SuperTwistingObserver(3.0, 5.0, x1=3.1, x2=0.5, wrap=True)
    y = 3.1
    for _ in range(2000):  # a heading turning through +pi at 0.5 rad/s
        y = wrap_pi(y + 0.5 * 0.002)
        e = o.update(y, 0.0, 0.002)
        assert abs(e) < 0.05
        assert -math.pi < o.x1 <= math.pi
    assert o.x2 == pytest.approx(0.5, abs=0.05)


# ---------------------------------------------------------------------------------------------
# the estimator on the synthetic truth
# ---------------------------------------------------------------------------------------------
def test_noise_free_trajectory_is_tracked_closely():
    est, _ = make()
    mx, _ = fly(Truth(noise=False), est)
    assert max(mx["roll"], mx["pitch"], mx["yaw"]) < 0.1 * DEG
    assert mx["z"] < 0.01 and mx["vz"] < 0.02
    assert max(mx["x"], mx["y"]) < 0.01 and max(mx["vx"], mx["vy"]) < 0.01
    assert max(mx["p"], mx["q"], mx["r"]) < 1e-4
    # angle observers: the paper's Euler rates, within the discrete chattering beta * dt
    beta_a = est.param("STO_A_BETA")
    assert max(mx["droll"], mx["dpitch"]) < 3 * beta_a * DT
    assert est.rejected == 0 and est.gps_rejected == 0


def test_noisy_trajectory_with_biases():
    est, _ = make()
    mx, rms = fly(Truth(noise=True, seed=3), est)
    assert max(mx["roll"], mx["pitch"]) < 0.5 * DEG
    assert mx["yaw"] < 1.0 * DEG
    assert mx["z"] < 0.04 and rms["z"] < 0.015
    assert mx["vz"] < 0.05 and rms["vz"] < 0.02
    assert max(mx["x"], mx["y"]) < 0.4 and max(mx["vx"], mx["vy"]) < 0.25
    assert max(rms["droll"], rms["dpitch"]) < 3 * DEG
    # learnt biases (truth: gyro (0.01, -0.02, 0.015) rad/s, accel z +0.05 m/s^2 FRD = -0.05 up)
    for b, b_true in zip(est.gyro_bias, (0.01, -0.02, 0.015)):
        assert b == pytest.approx(b_true, abs=0.002)
    assert est.accel_bias_z == pytest.approx(-0.05, abs=0.02)


def test_noise_high_altitude_stays_bounded():
    """4x noise, over several seeds: one seed's figure is mostly its draw of the ground means (the
    accel bias and baro zero from 2.8 s of still samples: about 5 mm/s^2 -> ~5 cm in flight with
    the noise-limited observer gains, and 1.7 cm of baro zero). With the accel bias from the 0.2 s alignment
    window only, seeds 4 and 6 gave 14 and 16 cm rms (27 and 46 cm max)."""
    zr = []
    for seed in range(1, 7):
        est, _ = make()
        mx, rms = fly(Truth(noise=True, seed=seed, baro_n=0.2, acc_n=0.2, gyro_n=0.02, mag_n=0.02, gps_p=1.2,
                            gps_v=0.4), est)
        assert rms["z"] < 0.07 and mx["z"] < 0.15, (seed, rms["z"], mx["z"])
        assert rms["vz"] < 0.05
        assert max(rms["roll"], rms["pitch"]) < 1.0 * DEG
        zr.append(rms["z"])
    assert sum(zr) / len(zr) < 0.05, zr


def _still(roll=0.0, pitch=0.0, yaw=0.0, baro=ALT0):
    def prof(t):
        return (roll, 0.0, 0.0), (pitch, 0.0, 0.0), (yaw, 0.0, 0.0), (0.0, 0.0, 0.0)
    return prof


def test_quick_alignment_on_the_ground():
    """Tilted, heading 100 deg, gyro biased: right within 0.5 s, converged within 1 s."""
    roll, pitch, yaw = math.radians(4.0), math.radians(-3.0), math.radians(100.0)
    tr = Truth(T=1.0, noise=True, profile=_still(roll, pitch, yaw), t_ground=1e9)
    est, _ = make()
    t_conv = None
    for t, s, gps, w, _ in tr.run():
        e = est.update(s, DT, w, 0.486)
        if gps is not None:
            est.update_gps(gps)
        if e.converged and t_conv is None:
            t_conv = t
        if t >= 0.5:
            assert abs(e.roll - roll) < 0.3 * DEG and abs(e.pitch - pitch) < 0.3 * DEG
            assert abs(wrap_pi(e.yaw - yaw)) < 1.0 * DEG
            assert abs(e.z) < 0.03 and abs(e.vz) < 0.05
    assert t_conv is not None and t_conv <= 1.0
    assert e.attitude_valid and e.alt_valid and e.pos_valid
    for b, b_true in zip(est.gyro_bias, (0.01, -0.02, 0.015)):
        assert b == pytest.approx(b_true, abs=0.002)


def test_not_valid_before_alignment():
    est, _ = make()
    s = SensorSample(az=-G, mx=0.21, mz=0.42, pressure_alt_m=100.0,
                     fields_updated=FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO)
    e = est.update(s, DT, Wrench(), 0.5)
    assert not (e.attitude_valid or e.alt_valid or e.pos_valid or e.converged)
    assert not est.update_gps(GpsSample(lat_deg=LAT0, lon_deg=LON0, alt_m=ALT0))


def _hover_until(est, t_end, z_up=0.0, k0=0):
    """Feed a still, level vehicle at altitude z_up (noise free)."""
    k = k0
    w = Wrench(0.486 * G, 0.0, 0.0, 0.0)
    while k * DT < t_end:
        s = SensorSample(time_us=round(k * DT * 1e6), az=-G, mx=0.21, mz=0.42,
                         pressure_alt_m=ALT0 + z_up, fields_updated=FIELDS_ACCEL | FIELDS_GYRO)
        if k % 5 == 0:
            s.fields_updated |= FIELDS_MAG
        if k % 10 == 0:
            s.fields_updated |= FIELDS_BARO
        e = est.update(s, DT, w, 0.486)
        k += 1
    return e, k


def test_altitude_observer_finite_time_from_half_a_metre():
    """The paper's observer (no bias integral) with gains for f+ = 2 m/s^2 (alpha 2.12, beta 2.2):
    a 0.5 m observer error is < 1 cm within 1 s without noise. The noise-tuned defaults (f+ = 0.02,
    bias integral on) take about 9 s (docs/ESTIMATION.md: the trade-off)."""
    fast = {"STO_Z_ALPHA": 2.12, "STO_Z_BETA": 2.2, "STO_Z_BIAS_K": 0.0}
    for params, t_max in ((fast, 1.0), ({}, 10.0)):
        est, _ = make(params)
        e, k = _hover_until(est, 1.0, z_up=0.0)
        est.sto_z.x1 += 0.5
        t0 = k * DT
        last_bad = t0
        while k * DT < t0 + 12.0:
            e, k = _hover_until(est, (k + 1) * DT, k0=k)
            if abs(e.z) >= 0.01:
                last_bad = k * DT
        assert last_bad - t0 < t_max, (params, last_bad - t0)
        # with the bias integral a velocity tail remains: it learnt beta * K * t_reach of fake bias
        assert abs(e.vz) < (0.01 if params else 0.05)


def test_frames_ned_and_z_up_boundary():
    """Mid-climb (3 m in 6 s, at peak speed): z (NED) negative, vz negative, az_up about 0."""
    def climb(t):
        s = _minjerk(t, 1.0, 7.0)
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (3.0 * s[0], 3.0 * s[1], 3.0 * s[2])
    est, _ = make()
    mx, _ = fly(Truth(T=4.0 + DT, noise=False, profile=climb, t_ground=0.0), est)
    e = est.state
    assert e.z == pytest.approx(-1.5, abs=0.01)
    assert e.vz == pytest.approx(-0.9375, abs=0.01)
    assert abs(e.az_up) < 0.01
    assert mx["z"] < 0.01 and mx["vz"] < 0.02


def test_gps_aided_tilt_beats_accelerometer_in_a_sustained_tilt():
    """A 10 deg roll held for 4 s accelerates the vehicle sideways; the accelerometer still reads
    (0, 0, -T/m) in the body. Taken as gravity it drags the estimate back to level; the GPS-aided
    filter (ATT_ACC_COMP = 1) keeps it."""
    def tilt(t):
        a, b = _minjerk(t, 6.0, 7.0), _minjerk(t, 11.0, 12.0)
        amp = math.radians(10.0)
        r = amp * a[0] * (1.0 - b[0])
        dr = amp * (a[1] * (1.0 - b[0]) - a[0] * b[1])
        return (r, dr, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)
    errs = {}
    for comp in (0.0, 1.0):
        est, _ = make({"ATT_ACC_COMP": comp})
        mx, _ = fly(Truth(T=12.0, noise=True, seed=2, profile=tilt, t_ground=0.0), est, t_from=4.0)
        errs[comp] = mx["roll"]
    assert errs[1.0] < 0.3 * DEG
    assert errs[0.0] > 2.0 * errs[1.0]


# ---------------------------------------------------------------------------------------------
# robustness
# ---------------------------------------------------------------------------------------------
def _all_finite(e: StateEstimate) -> bool:
    vals = [e.roll, e.pitch, e.yaw, e.p, e.q, e.r, e.x, e.y, e.z, e.vx, e.vy, e.vz, e.az_up,
            e.alt_obs_err_m, *e.att_obs_err]
    return all(math.isfinite(v) for v in vals)


def test_non_finite_inputs_never_reach_the_outputs():
    rng = random.Random(7)
    bad = (math.nan, math.inf, -math.inf, 1e300)
    n_bad = 0

    def hook(t, s, gps, w):
        nonlocal n_bad
        if rng.random() < 0.03:
            group = rng.choice(("acc", "gyro", "mag", "baro", "wrench", "gps"))
            v = rng.choice(bad)
            if group == "acc":
                s.ay = v
            elif group == "gyro":
                s.gz = v
            elif group == "mag" and s.fields_updated & FIELDS_MAG:
                s.mx = v
            elif group == "baro" and s.fields_updated & FIELDS_BARO:
                s.pressure_alt_m = v
            elif group == "wrench":
                w.tx = v
            elif group == "gps" and gps is not None:
                gps.lat_deg = v
            else:
                return
            n_bad += 1

    est, _ = make()
    checked = []
    orig_update = est.update

    def update(s, dt, w, m):
        e = orig_update(s, dt, w, m)
        checked.append(_all_finite(e) and all(math.isfinite(x) for x in est.obs_rates))
        return e

    est.update = update  # type: ignore[method-assign]
    mx, _ = fly(Truth(T=14.0, noise=True, seed=4), est, hook=hook)
    assert all(checked)
    assert est.rejected >= n_bad * 0.9 and n_bad > 50
    # a few percent of lost samples do not hurt
    assert max(mx["roll"], mx["pitch"]) < 1.0 * DEG
    assert mx["z"] < 0.05


def test_rejected_gyro_samples_hold_the_rates_bit_identical():
    """Over rejected gyro samples the estimator holds the last good one and does not learn the
    bias from it: the rates stay bit-identical, the controllers' signal that nothing is new (their
    disturbance observers and integrals pause on it)."""
    held = []
    state = {"bad_from": 4.0}  # (not yawing: the bias is learnt below the spin limit only)

    def hook(t, s, gps, w):
        if t >= state["bad_from"]:
            s.ax = math.nan
            s.gy = math.inf

    est, _ = make()
    orig_update = est.update

    def update(s, dt, w, m):
        e = orig_update(s, dt, w, m)
        if e.time_us * 1e-6 >= state["bad_from"] + 0.01:
            held.append((e.p, e.q, e.r))
        return e

    est.update = update  # type: ignore[method-assign]
    fly(Truth(T=4.5, noise=True, seed=3), est, hook=hook)
    assert len(held) > 50 and len(set(held)) == 1


def test_nan_mass_and_model_mode():
    est, _ = make({"STO_Z_MODE": 1.0})
    tr = Truth(T=6.0, noise=False)
    for t, s, _gps, w, _ in tr.run():
        e = est.update(s, DT, w, math.nan if int(t * 10) % 3 == 0 else 0.486)
    assert _all_finite(e)


def test_dt_guard():
    est, _ = make()
    e, k = _hover_until(est, 1.0, z_up=1.0)
    snap = (e.roll, e.pitch, e.yaw, e.z, e.vz)
    s = SensorSample(time_us=10**7, az=-G, fields_updated=FIELDS_ACCEL | FIELDS_GYRO)
    for dt in (0.0, -0.01, math.nan):
        e = est.update(s, dt, Wrench(), 0.486)
        assert (e.roll, e.pitch, e.yaw, e.z, e.vz) == snap
    assert est.dt_skipped == 3
    e = est.update(s, 5.0, Wrench(), 0.486)  # a long gap is integrated as DT_MAX at most
    assert est.dt_clamped == 1 and _all_finite(e)
    assert abs(e.vz) < 0.05


def test_fields_updated_gates_baro_and_mag():
    est, _ = make()
    e, k = _hover_until(est, 1.0)
    # garbage in baro and mag fields without their bits set: ignored (no rejection either)
    for _ in range(500):
        s = SensorSample(time_us=round(k * DT * 1e6), az=-G, mx=-5.0, my=3.0, mz=0.0,
                         pressure_alt_m=ALT0 + 50.0, fields_updated=FIELDS_ACCEL | FIELDS_GYRO)
        e = est.update(s, DT, Wrench(0.486 * G), 0.486)
        k += 1
    assert abs(e.z) < 0.01 and abs(e.yaw) < 0.01 * DEG
    assert est.rejected == 0


def test_sensor_timeouts_clear_validity():
    est, _ = make()
    e, k = _hover_until(est, 1.0)
    assert e.attitude_valid and e.alt_valid and e.converged
    for _ in range(300):  # 0.6 s without baro
        s = SensorSample(az=-G, fields_updated=FIELDS_ACCEL | FIELDS_GYRO)
        e = est.update(s, DT, Wrench(0.486 * G), 0.486)
    assert e.attitude_valid and not e.alt_valid and not e.converged
    for _ in range(60):  # and no gyro either
        e = est.update(SensorSample(fields_updated=FIELDS_ACCEL, az=-G), DT, Wrench(), 0.486)
    assert not e.attitude_valid


# ---------------------------------------------------------------------------------------------
# GPS / horizontal
# ---------------------------------------------------------------------------------------------
def test_geo_round_trip_and_simulator_constant():
    n, e, d = geo.ned_from_geodetic(*geo.geodetic_from_ned(123.4, -56.7, -8.9, LAT0, LON0, ALT0),
                                    LAT0, LON0, ALT0)
    assert (n, e, d) == pytest.approx((123.4, -56.7, -8.9), abs=1e-6)
    assert geo.ned_from_geodetic(0.0, 179.9999, 0.0, 0.0, -179.9999, 0.0)[1] == pytest.approx(-22.26, abs=0.01)
    sensors = pytest.importorskip("sim_bridge.sensors")
    assert geo.EARTH_RADIUS_M == sensors.EARTH_RADIUS_M


def test_gps_position_fusion_converges_and_sets_the_origin():
    """Level cruise at (2, -1) m/s from a 3 m initial error (the first fix is off by 3 m): the gate
    rejects the first disagreeing fixes, then the covariance has grown and the filter converges."""
    est, _ = make({"EKF_GPS_P_NOISE": 0.3})
    e, k = _hover_until(est, 0.5)
    rng = random.Random(11)
    first = True
    vn, ve = 2.0, -1.0
    errs = []
    for i in range(300):  # 30 s at 10 Hz, the IMU in between
        t = i * 0.1
        n_true, e_true = vn * t, ve * t
        off = 3.0 if first else 0.0
        lat, lon, alt = geo.geodetic_from_ned(n_true + off + 0.3 * rng.gauss(0, 1), e_true + 0.3 * rng.gauss(0, 1),
                                              0.0, LAT0, LON0, ALT0)
        ok = est.update_gps(GpsSample(lat_deg=lat, lon_deg=lon, alt_m=alt, vn=vn + 0.1 * rng.gauss(0, 1),
                                      ve=ve + 0.1 * rng.gauss(0, 1), eph_m=0.3))
        if first:  # the origin is that first (wrong) fix: truth in the estimator's frame is shifted
            assert ok and est.origin_lat_deg == pytest.approx(lat) and est.origin_lon_deg == pytest.approx(lon)
            n0, e0, _ = geo.ned_from_geodetic(lat, lon, alt, LAT0, LON0, ALT0)
            first = False
        e, k = _hover_until(est, (k + 50) * DT, k0=k)
        if i > 150:
            errs.append((e.x - (n_true + 0.1 * vn - n0), e.y - (e_true + 0.1 * ve - e0), e.vx - vn, e.vy - ve))
    assert e.pos_valid
    for i in range(4):
        rms = math.sqrt(sum(a[i] ** 2 for a in errs) / len(errs))
        assert rms < (0.25 if i < 2 else 0.1), (i, rms)
        assert max(abs(a[i]) for a in errs) < (0.7 if i < 2 else 0.3), i
    lat, lon, alt = est.global_position()
    n, e_, _ = geo.ned_from_geodetic(lat, lon, alt, est.origin_lat_deg, est.origin_lon_deg, est.origin_alt_m)
    assert (n, e_) == pytest.approx((est.state.x, est.state.y), abs=1e-6)


def test_gps_outlier_rejected_then_reset_on_persistent_jump():
    est, _ = make()
    e, k = _hover_until(est, 0.5)
    fix = dict(lat_deg=LAT0, lon_deg=LON0, alt_m=ALT0, vn=0.0, ve=0.0, eph_m=0.5)
    for _ in range(30):
        assert est.update_gps(GpsSample(**fix))
        e, k = _hover_until(est, (k + 50) * DT, k0=k)
    jump = dict(fix, lat_deg=geo.geodetic_from_ned(50.0, 0.0, 0.0, LAT0, LON0, ALT0)[0])
    assert not est.update_gps(GpsSample(**jump))
    assert est.gps_rejected == 1 and abs(est.state.x) < 0.1
    for _ in range(60):  # the jump persists: after 5 s the filter resets to GPS
        est.update_gps(GpsSample(**jump))
        e, k = _hover_until(est, (k + 50) * DT, k0=k)
    assert est.state.x == pytest.approx(50.0, abs=0.5)
    assert e.pos_valid


def test_gps_timeout_clears_pos_valid():
    est, _ = make()
    e, k = _hover_until(est, 0.5)
    est.update_gps(GpsSample(lat_deg=LAT0, lon_deg=LON0, alt_m=ALT0))
    e, k = _hover_until(est, k * DT + 0.5, k0=k)
    assert e.pos_valid
    e, k = _hover_until(est, k * DT + 0.6, k0=k)
    assert not e.pos_valid
    assert not est.update_gps(GpsSample(lat_deg=LAT0, lon_deg=LON0, fix_type=2))


# ---------------------------------------------------------------------------------------------
# parameters at run time, reset
# ---------------------------------------------------------------------------------------------
def test_param_change_applies_without_a_jump():
    est, store = make()
    e, k = _hover_until(est, 1.0, z_up=0.0)
    before = (e.roll, e.pitch, e.yaw, e.z, e.vz, e.x)
    store.set("STO_Z_ALPHA", 2.0)
    store.set("STO_Z_BETA", 3.0)
    store.set("STO_A_BETA", 20.0)
    store.set("ATT_W_MAG", 0.5)
    store.set("STO_Z_MODE", 1.0)
    assert (est.sto_z.alpha, est.sto_z.beta) == (store.get("STO_ZM_ALPHA"), store.get("STO_ZM_BETA"))
    assert est.sto_roll.beta == 20.0 and est.param("ATT_W_MAG") == 0.5
    store.set("STO_Z_MODE", 0.0)
    assert (est.sto_z.alpha, est.sto_z.beta) == (2.0, 3.0)
    e, k = _hover_until(est, k * DT + DT, k0=k)
    after = (e.roll, e.pitch, e.yaw, e.z, e.vz, e.x)
    # no reset, no jump: one step moves the states by at most what one step of the new gains does
    assert after == pytest.approx(before, abs=3.0 * DT + 1e-6)
    # and the new gains act: the 0.5 m error now closes within 1 s
    est.sto_z.x1 += 0.5
    e, k = _hover_until(est, k * DT + 1.0, k0=k)
    assert abs(e.z) < 0.01


def test_declination_param_sets_the_heading_reference():
    est, store = make({"ATT_MAG_DECL": 10.0})
    e, k = _hover_until(est, 0.5)
    assert e.yaw == pytest.approx(math.radians(10.0), abs=1e-3)  # field points to magnetic north


def test_reset_starts_over():
    est, _ = make()
    e, k = _hover_until(est, 1.0, z_up=2.0)
    est.update_gps(GpsSample(lat_deg=LAT0, lon_deg=LON0, alt_m=ALT0))
    assert est.aligned and e.converged
    est.reset()
    assert not est.aligned and not est.state.converged and est.state.z == 0.0
    assert math.isnan(est.origin_lat_deg) and est.rejected == 0
    e, k = _hover_until(est, k * DT + 1.0, z_up=5.0, k0=k)  # new baro zero at the new altitude
    assert e.converged and abs(e.z) < 0.01


# ---------------------------------------------------------------------------------------------
# helpers and cost
# ---------------------------------------------------------------------------------------------
def test_attitude_helpers():
    for r, p, y in ((0.1, -0.2, 2.5), (-1.0, 0.5, -3.0), (0.0, 0.0, math.pi)):
        q = quat_from_euler(r, p, y)
        assert euler_from_quat(*q) == pytest.approx((r, p, wrap_pi(y)), abs=1e-12)
    g = 9.8
    f = (g * math.sin(0.2), -g * math.sin(0.1) * math.cos(0.2), -g * math.cos(0.1) * math.cos(0.2))
    assert tilt_from_accel(*f) == pytest.approx((0.1, 0.2))
    # body field of heading 1.0 rad, tilted: the heading comes back
    q0, q1, q2, q3 = quat_from_euler(0.1, 0.2, 1.0)
    R = ((q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)),
         (2 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 - q0 * q1)),
         (2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3))
    mb = [R[0][i] * MAG_NED[0] + R[1][i] * MAG_NED[1] + R[2][i] * MAG_NED[2] for i in range(3)]
    assert heading_from_mag(*mb, 0.1, 0.2) == pytest.approx(1.0)
    assert wrap_pi(math.pi) == pytest.approx(math.pi) and wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi + 0.1) == pytest.approx(-math.pi + 0.1)


def test_update_reuses_its_output_and_does_not_leak():
    est, _ = make()
    samples = [(s, g, w) for _, s, g, w, _ in Truth(T=4.0, noise=True).run()]
    out = est.state
    for s, g, w in samples[:1000]:
        assert est.update(s, DT, w, 0.486) is out
        if g is not None:
            est.update_gps(g)
    blocks = sys.getallocatedblocks()
    for s, g, w in samples[1000:]:
        est.update(s, DT, w, 0.486)
        if g is not None:
            est.update_gps(g)
    assert sys.getallocatedblocks() - blocks < 50


def test_per_step_cost_smoke():
    """Reports the cost per update (~4.5 us on the dev machine; the figure is the benchmarks')."""
    est, _ = make()
    samples = [(s, g, w) for _, s, g, w, _ in Truth(T=6.0, noise=True).run()]
    for s, _g, w in samples[:2000]:
        est.update(s, DT, w, 0.486)
    up = est.update
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for s, _g, w in samples[2000:]:
            up(s, DT, w, 0.486)
        best = min(best, (time.perf_counter() - t0) / (len(samples) - 2000))
    print(f"Estimator.update: {best * 1e6:.1f} us")  # (reported: timing figures are the benchmarks')
    e = up(samples[-1][0], DT, samples[-1][2], 0.486)
    assert all(type(getattr(e, k)) is float for k in ("z", "vz", "roll", "x"))  # no numpy in the hot path


def test_altitude_observer_recovers_from_a_lost_velocity():
    """A touchdown whose deceleration the IMU clipped leaves the observer believing it still falls
    at 3 m/s while the baro says it stopped. With the noise gains alone (beta 0.022 m/s^2) that
    takes minutes to unwind -- it once flew a vehicle away. The recovery monitor switches to the
    fast gains and the estimate is back within seconds; then the noise gains return."""
    est, _ = make()
    e, k = _hover_until(est, 1.0, z_up=0.0)
    assert est.z_recoveries == 0
    est.sto_z.x2 -= 3.0  # believed vertical speed 3 m/s downward
    t0 = k * DT
    worst_late = 0.0
    while k * DT < t0 + 6.0:
        e, k = _hover_until(est, (k + 1) * DT, k0=k)
        if k * DT > t0 + 3.0:
            worst_late = max(worst_late, abs(e.z), abs(e.vz))
    assert est.z_recoveries >= 1
    assert worst_late < 0.05, worst_late
    assert not est.z_fast, "the noise gains must come back once the estimate has recovered"


def test_accel_bias_refined_while_still():
    """The vertical accel bias is the mean over the whole still time on the ground, not only the
    0.2 s alignment window: 100 samples of 0.05 m/s^2 noise leave 5 mm/s^2 (rms over seeds; ~1.5 cm
    of altitude error for many seconds in flight), 3 s of still samples about 1.3 mm/s^2."""
    errs = []
    for seed in range(1, 9):
        est, _ = make()
        for _t, s, _gps, w, _ in Truth(T=3.0, seed=seed, profile=_still(), t_ground=1e9).run():
            est.update(s, DT, w, 0.486)
        errs.append(est.accel_bias_z - (-0.05))  # truth: +0.05 m/s^2 FRD z = -0.05 up
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms < 2.5e-3, errs


def test_refinement_at_high_accel_noise_is_not_ended_by_the_noise():
    """At 0.3 m/s^2 of accel noise (the top of campaigns/paper_robustness.toml) the motion test of
    the still refinement scales with the noise measured at alignment: noise alone never ends it
    (the fixed 0.15 m/s^2 was 3.6 sigma of the filtered noise and ended it within a second in most
    seeds, leaving the 0.2 s alignment's bias, up to 0.05 m/s^2: one campaign flight crashed on
    that), so 3 s of still samples set the bias to a few mm/s^2; a real take-off still ends it."""
    errs, ended = [], []
    for seed in range(1, 9):
        est, _ = make()
        for _t, s, _gps, w, _ in Truth(T=3.0, seed=seed, acc_n=0.3, profile=_still(), t_ground=1e9).run():
            est.update(s, DT, w, 0.486)
        ended.append(not est._refining)
        errs.append(est.accel_bias_z - (-0.05))
    assert not any(ended), ended
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms < 0.012, errs  # 0.3 / sqrt(1400 samples) = 8 mm/s^2 (one axis)

    est, _ = make()  # a take-off at 1 m/s^2 after 2 s on the ground ends the refinement at once
    t_end = None
    for t, s, _gps, w, _ in Truth(T=3.0, seed=3, acc_n=0.3, t_ground=2.0,
                                  profile=lambda t: ((0, 0, 0), (0, 0, 0), (0, 0, 0),
                                                     (0.5 * max(t - 2.0, 0.0) ** 2, max(t - 2.0, 0.0),
                                                      1.0 if t >= 2.0 else 0.0))).run():
        est.update(s, DT, w, 0.486)
        if t_end is None and not est._refining and t > 0.5:
            t_end = t
    assert t_end is not None and 2.0 <= t_end < 2.1, t_end
