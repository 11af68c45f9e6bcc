"""fc.control on its own: mixer, reference generator, ASMC (Lyapunov, adaptation, projection),
attitude SMC, PID baseline, NaN safety, bumpless parameter changes.

Closed-loop checks use a tiny 6-DOF model defined here (ZYX Euler kinematics, FRD body-rate
dynamics with the same coupling and gyroscopic terms as eq. (4)-(6), first-order motor lag), so
these tests do not depend on the simulator package. No processes, no sockets.
"""
from __future__ import annotations

import math
import random
import time

import pytest

from fc.airframe import Vehicle
from fc.control import (
    PARAMS,
    AltitudeAsmc,
    AsmcController,
    ControlChain,
    Mixer,
    PidController,
    ReferenceGenerator,
    accel_to_attitude,
    make_controller,
    ned_to_up,
)
from fc.geometry import G, wrap_pi
from fc.messages import Reference, Setpoint, StateEstimate, Wrench
from fc.params import ParamStore

GEOMS = ("plus", "x")


def store(**over) -> ParamStore:
    st = ParamStore(PARAMS)
    for k, v in over.items():
        st.set(k, v)
    return st


# ------------------------------------------------------------------------------------------
# a tiny 6-DOF quadrotor for closed-loop checks
class Quad6:
    def __init__(self, v: Vehicle, mass: float | None = None):
        self.v = v
        self.m = v.mass if mass is None else mass
        rs = v.rotors
        self.kx = [-r.y * v.b for r in rs]
        self.ky = [r.x * v.b for r in rs]
        self.kz = [r.spin * v.d for r in rs]
        self.s = [r.spin for r in rs]
        self.x = self.y = self.z = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.roll = self.pitch = self.yaw = 0.0
        self.p = self.q = self.r = 0.0
        self.w = [0.0] * 4
        self.fz = 0.0  # external force, N, NED down
        self.a_up = 0.0  # vertical acceleration of the last step, z up (what the estimator's az_up measures)

    def hover(self, z: float = -1.0) -> Quad6:
        self.z = z
        self.w = [math.sqrt(self.m * G / (4 * self.v.b))] * 4
        return self

    def step(self, u, dt: float, sub: int = 2) -> None:
        v = self.v
        h = dt / sub
        wc = [min(max(ui, 0.0), 1.0) * v.w_max for ui in u]
        f = math.exp(-h / v.motor_tau)
        for _ in range(sub):
            w = self.w
            for i in range(4):
                w[i] = wc[i] + (w[i] - wc[i]) * f
            w2 = [wi * wi for wi in w]
            T = v.b * sum(w2)
            tx = sum(k * a for k, a in zip(self.kx, w2))
            ty = sum(k * a for k, a in zip(self.ky, w2))
            tz = sum(k * a for k, a in zip(self.kz, w2))
            jo = v.Jr * sum(s * wi for s, wi in zip(self.s, w))
            cr, sr = math.cos(self.roll), math.sin(self.roll)
            cp, sp = math.cos(self.pitch), math.sin(self.pitch)
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            tm = T / self.m
            ax = -tm * (cy * sp * cr + sy * sr)
            ay = -tm * (sy * sp * cr - cy * sr)
            az = -tm * cp * cr + G + self.fz / self.m
            p, q, r = self.p, self.q, self.r
            dp = (tx + (v.Iyy - v.Izz) * q * r + jo * q) / v.Ixx
            dq = (ty + (v.Izz - v.Ixx) * p * r - jo * p) / v.Iyy
            dr = (tz + (v.Ixx - v.Iyy) * p * q) / v.Izz
            self.vx += ax * h
            self.vy += ay * h
            self.vz += az * h
            self.a_up = -az
            self.x += self.vx * h
            self.y += self.vy * h
            self.z += self.vz * h
            self.p += dp * h
            self.q += dq * h
            self.r += dr * h
            self.roll += (p + (q * sr + r * cr) * math.tan(self.pitch)) * h
            self.pitch += (q * cr - r * sr) * h
            self.yaw = wrap_pi(self.yaw + (q * sr + r * cr) / cp * h)

    def estimate(self, est: StateEstimate, rnd=None, s_pos=0.0, s_vel=0.0) -> StateEstimate:
        n = (lambda s: rnd.gauss(0.0, s)) if rnd is not None else (lambda s: 0.0)
        est.x, est.y, est.z = self.x + n(s_pos), self.y + n(s_pos), self.z + n(s_pos)
        est.vx, est.vy, est.vz = self.vx + n(s_vel), self.vy + n(s_vel), self.vz + n(s_vel)
        est.roll, est.pitch, est.yaw = self.roll, self.pitch, self.yaw
        est.p, est.q, est.r = self.p, self.q, self.r
        est.az_up = self.a_up
        return est


def fly(ctrl: int, sp: Setpoint, seconds: float, geometry: str = "plus", rate: float = 500.0,
        events=(), st: ParamStore | None = None, on_step=None, quad: Quad6 | None = None):
    """Closed loop of ControlChain + Quad6 (truth as estimate). Returns (quad, chain, log)."""
    v = Vehicle(geometry=geometry)
    st = st or store()
    st.set("FC_CTRL", ctrl)
    ch = ControlChain(v, st)
    quad = quad or Quad6(v).hover(-1.0)
    est = quad.estimate(StateEstimate())
    dt = 1.0 / rate
    ch.control(Setpoint(idle=True), est, dt, True)
    log = []
    events = sorted(events)
    for k in range(int(round(seconds * rate))):
        t = k * dt
        while events and events[0][0] <= t:
            events.pop(0)[1](quad)
        quad.estimate(est)
        u = ch.control(sp, est, dt, True)
        assert all(0.0 <= x <= 1.0 for x in u)
        if on_step is not None:
            on_step(t, quad, ch)
        quad.step(u, dt)
        log.append((t, -quad.z, -ch.ref.z, ch.ctrl.mass_hat, quad.m, ch.ctrl.wrench.thrust))
    return quad, ch, log


# ------------------------------------------------------------------------------------------
# parameters and API
def test_params_every_gain_declared_with_unit_doc_and_range():
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    for p in PARAMS:
        assert 1 <= len(p.name) <= 16 and p.doc and p.min <= p.default <= p.max, p
    required = """ASMC_Z_LAM ASMC_Z_K ASMC_Z_ETA ASMC_Z_PHI ASMC_GAMMA ASMC_M0 ASMC_M_MIN ASMC_M_MAX ASMC_S_DZ
        SMC_RP_LAM SMC_RP_K SMC_RP_ETA SMC_RP_PHI SMC_Y_LAM SMC_Y_K SMC_Y_ETA SMC_Y_PHI MPC_XY_P
        MPC_XY_VEL_P_ACC MPC_XY_VEL_MAX MPC_Z_VEL_MAX_UP MPC_Z_VEL_MAX_DN MPC_ACC_HOR MPC_TILTMAX_AIR FC_CTRL
        MPC_XY_VEL_I_ACC MPC_Z_P MPC_Z_VEL_P_ACC MPC_Z_VEL_I_ACC MC_ROLL_P MC_ROLLRATE_P MC_ROLLRATE_I
        MC_ROLLRATE_D MC_PITCH_P MC_PITCHRATE_P MC_PITCHRATE_I MC_PITCHRATE_D MC_YAW_P MC_YAWRATE_P
        MC_YAWRATE_I MPC_THR_HOVER""".split()
    assert not [n for n in required if n not in names]
    st = store()
    assert st.get("ASMC_M0") == pytest.approx(0.486)
    # PX4 defaults of the baseline
    for n, v in (("MPC_XY_P", 0.95), ("MPC_XY_VEL_P_ACC", 1.8), ("MPC_XY_VEL_I_ACC", 0.4), ("MPC_Z_P", 1.0),
                 ("MPC_Z_VEL_P_ACC", 4.0), ("MPC_Z_VEL_I_ACC", 2.0), ("MC_ROLL_P", 6.5),
                 ("MC_ROLLRATE_P", 0.15), ("MC_ROLLRATE_I", 0.2), ("MC_ROLLRATE_D", 0.003)):
        assert st.get(n) == pytest.approx(v), n


def test_make_controller_follows_fc_ctrl():
    v = Vehicle()
    assert isinstance(make_controller(v, store(FC_CTRL=0)), AsmcController)
    c = make_controller(v, store(FC_CTRL=1))
    assert isinstance(c, PidController) and c.mass_hat == pytest.approx(v.mass)


def test_the_one_frame_conversion():
    assert ned_to_up(-2.0, 0.5, -1.0) == (2.0, -0.5, 1.0)
    assert wrap_pi(3.5) == pytest.approx(3.5 - 2 * math.pi)
    assert wrap_pi(-7.0) == pytest.approx(-7.0 + 2 * math.pi)


# ------------------------------------------------------------------------------------------
# mixer
@pytest.mark.parametrize("geometry", GEOMS)
def test_mixer_round_trip_recovers_the_wrench(geometry):
    v = Vehicle(geometry=geometry)
    mx = Mixer(v)
    rnd = random.Random(3)
    u = [0.0] * 4
    for _ in range(200):
        w = Wrench(thrust=rnd.uniform(2.0, 7.0), tx=rnd.uniform(-0.1, 0.1), ty=rnd.uniform(-0.1, 0.1),
                   tz=rnd.uniform(-0.01, 0.01))
        assert mx.mix(w, u) is False
        back = mx.forward([x * x for x in u])
        assert back == pytest.approx((w.thrust, w.tx, w.ty, w.tz), rel=1e-9, abs=1e-12)
        a = mx.achieved
        assert (a.thrust, a.tx, a.ty, a.tz) == pytest.approx(back)
        assert mx.w == pytest.approx([x * v.w_max for x in u])


def test_mixer_hover_speed_is_pinned():
    v = Vehicle()
    mx = Mixer(v)
    u = [0.0] * 4
    mx.mix(Wrench(thrust=v.mass * G), u)
    assert [x * v.w_max for x in u] == pytest.approx([199.9] * 4, abs=0.05)
    assert mx.omega_bar == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("geometry", GEOMS)
def test_mixer_cuts_yaw_before_roll_pitch_thrust(geometry):
    v = Vehicle(geometry=geometry)
    mx = Mixer(v)
    u = [0.0] * 4
    dem = Wrench(thrust=5.0, tx=0.08, ty=-0.05, tz=5.0)  # yaw far beyond what exists
    assert mx.mix(dem, u) is True
    a = mx.achieved
    assert mx.yaw_cut and not mx.rp_cut and not mx.thrust_cut
    assert (a.thrust, a.tx, a.ty) == pytest.approx((dem.thrust, dem.tx, dem.ty), rel=1e-9)
    assert 0.0 < a.tz < dem.tz and all(0.0 <= x <= 1.0 for x in u)
    assert max(u) == pytest.approx(1.0) or min(u) == pytest.approx(0.0)  # yaw used all the room left


@pytest.mark.parametrize("geometry", GEOMS)
def test_mixer_roll_pitch_before_collective_then_scaled(geometry):
    v = Vehicle(geometry=geometry)
    mx = Mixer(v)
    u = [0.0] * 4
    # near full thrust, a roll demand that fits only if the collective comes down
    dem = Wrench(thrust=0.95 * v.thrust_max, tx=0.2, ty=0.0, tz=0.0)
    assert mx.mix(dem, u) is True
    assert mx.thrust_cut and not mx.rp_cut
    assert mx.achieved.tx == pytest.approx(dem.tx, rel=1e-9) and mx.achieved.thrust < dem.thrust
    # a roll/pitch demand beyond the whole motor range: scaled, direction kept
    dem = Wrench(thrust=0.5 * v.thrust_max, tx=5.0, ty=2.5, tz=0.0)
    mx.mix(dem, u)
    a = mx.achieved
    assert mx.rp_cut and a.tx > 0.0 and a.ty / a.tx == pytest.approx(0.5, rel=1e-9)
    # low collective: roll/pitch scaled rather than the collective raised (no airmode)
    dem = Wrench(thrust=0.05 * v.thrust_max, tx=0.3, ty=0.0, tz=0.0)
    mx.mix(dem, u)
    assert mx.rp_cut and mx.achieved.thrust == pytest.approx(dem.thrust, rel=1e-9)
    assert min(u) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_mixer_nonfinite_wrench_gives_zero_motors(bad):
    mx = Mixer(Vehicle())
    for field in ("thrust", "tx", "ty", "tz"):
        w = Wrench(thrust=4.0)
        setattr(w, field, bad)
        u = [0.5] * 4
        assert mx.mix(w, u) is True and u == [0.0] * 4 and mx.nonfinite


def test_mixer_px4_torque_scale():
    v = Vehicle()
    tm = v.b * v.w_max ** 2
    sr, sp, sy = Mixer(v).torque_scale_px4()
    assert sr == pytest.approx(math.sqrt(2) * v.l * tm) and sp == pytest.approx(sr)
    assert sy == pytest.approx(2 * math.sqrt(2) * v.d * v.w_max ** 2)
    sr, sp, sy2 = Mixer(Vehicle(geometry="x")).torque_scale_px4()
    assert sr == pytest.approx(2 * v.l * tm) and sy2 == pytest.approx(sy)


# ------------------------------------------------------------------------------------------
# altitude ASMC: Lyapunov, adaptation, projection, dead-zone, anti-windup
def _alt_loop(m_true, m0, seconds, dt, st, zd_fn, noise=None, seed=0, record=None):
    """Altitude-only loop: exact plant m ddz = cc U1 - m g (U1 held over the step)."""
    st.set("MPC_THR_MIN", 0.0)
    alt = AltitudeAsmc(1e9, st)  # thrust clamp out of the way
    alt.m_hat = m0
    z, dz = 0.0, 0.0
    rnd = random.Random(seed)
    cc = math.cos(0.1) * math.cos(-0.05)
    for k in range(int(round(seconds / dt))):
        t = k * dt
        zd, dzd, ddzd = zd_fn(t)
        zm, dzm = z, dz
        if noise:
            zm += rnd.gauss(0.0, noise[0])
            dzm += rnd.gauss(0.0, noise[1])
        u1 = alt.update(zm, dzm, zd, dzd, ddzd, cc, dt)
        a = cc * u1 / m_true - G
        z += dz * dt + 0.5 * a * dt * dt
        dz += a * dt
        if record is not None:
            record(t, z, dz, alt)
    return alt, z, dz


def _traj(t):
    return 0.5 * math.sin(0.8 * t), 0.4 * math.cos(0.8 * t), -0.32 * math.sin(0.8 * t)


@pytest.mark.parametrize("eta", [0.0, 0.3])
def test_lyapunov_function_of_eq19_never_increases(eta):
    st = store(ASMC_S_DZ=0.0, ASMC_M_MIN=0.01, ASMC_M_MAX=10.0, ASMC_Z_ETA=eta, MPC_THR_MIN=0.0, ASMC_U1_LPF=0.0)
    m, gamma = 0.686, st.get("ASMC_GAMMA")
    dt = 1e-4
    vs = []

    def rec(t, z, dz, alt):
        zd, dzd, _ = _traj(t + dt)
        s = (dz - dzd) + alt.lam * (z - zd)
        mt = m - alt.m_hat
        vs.append(0.5 * m * s * s + mt * mt / (2.0 * gamma))

    alt, _, _ = _alt_loop(m, 0.486, 6.0, dt, st, _traj, record=rec)
    rises = [b - a for a, b in zip(vs, vs[1:])]
    assert max(rises) <= 1e-8 * vs[0], max(rises)  # discretisation only
    assert vs[-1] < 0.05 * vs[0]  # and it really decreases
    assert alt.m_hat == pytest.approx(m, rel=0.02)


def _lyap_rows(dt, seconds=2.0):
    """(V, D) after every step of the exact altitude loop: V of eq. (19), D = -m K S^2 - m eta S sat."""
    st = store(ASMC_S_DZ=0.0, ASMC_M_MIN=0.01, ASMC_M_MAX=10.0, ASMC_Z_ETA=0.3, ASMC_U1_LPF=0.0)
    m, gamma = 0.686, st.get("ASMC_GAMMA")
    rows = []

    def rec(t, z, dz, alt):
        assert alt.adapting and not alt.u1_sat and not alt.tilt_clamped  # the exact law throughout
        zd, dzd, _ = _traj(t + dt)
        s = (dz - dzd) + alt.lam * (z - zd)
        mt = m - alt.m_hat
        sat = max(-1.0, min(1.0, s / alt.phi))
        rows.append((0.5 * m * s * s + mt * mt / (2.0 * gamma), -m * alt.K * s * s - m * alt.eta * s * sat))

    _alt_loop(m, 0.486, seconds, dt, st, _traj, record=rec)
    return rows


def test_lyapunov_derivative_is_exactly_minus_m_k_s2():
    """dV/dt = -m K S^2 - m eta S sat(S/Phi) along the loop (PAPER-NOTES: exact for this law).

    The identity is exact in continuous time. The sampled loop (U1 held over the step, m_hat
    updated by forward Euler with the S and w of the step's start) adds a first-order error: over a
    step V's S-part sees S move while the m_tilde-part used S_k, which leaves about
    ``-m_tilde w (S_mid - S_k) = m dS^2 dt / 2`` in dV/dt, plus terms of order
    ``m (K + lam) |S dS| dt``. Against dV/dt itself that error is not small. V's rate is the
    difference of the cancelling cross terms ``m S dS`` and ``m_tilde dm_hat / gamma`` (up to 1e2
    times larger), and S crosses zero, where dV/dt -> 0 but ``m dS^2 dt / 2`` does not. So a
    tolerance scaled by the cancelling terms would not hold either. At dt = 0.1 ms, t = 0.51 s, the
    error is 9e-6 W against cross terms of 2e-3 W: 26 % of dV/dt at lam 1.5, K 5, 190 % with the
    defaults. It halves with dt (measured at 0.2, 0.1, 0.05 ms).

    So the check removes the discretisation error instead of tolerating it. It runs the same loop
    at dt and dt/2, takes the difference quotient over the same interval h = 0.1 ms on both grids,
    and forms the Richardson combination ``2 err(dt/2) - err(dt)`` (error O(dt^2)). That must be
    within 1 % of dV/dt; seen: <= 0.2 %, 1e-8 W at the zero crossing. A wrong sign, a missing term
    or a wrong gain in the adaptation or in U1 leaves an error that does not shrink with dt, and
    fails (checked by breaking the law: the sign, the paper's regressor without -K S, no eta term,
    gamma 10 % off, no tilt compensation).
    """
    h = 1e-4
    coarse, fine = _lyap_rows(h), _lyap_rows(h / 2)
    # coarse[i] is the state at t = (i + 1) h, fine[2 i + 1] the same instant
    for i in range(99, len(coarse) - 1, 500):
        (v0, d0), (v1, d1) = coarse[i], coarse[i + 1]
        (w0, g0), (w1, g1) = fine[2 * i + 1], fine[2 * i + 3]
        dv = 0.5 * (g0 + g1)  # trapezoid of -m K S^2 - m eta S sat over [t, t + h]
        err_c = (v1 - v0) / h - 0.5 * (d0 + d1)
        err_f = (w1 - w0) / h - dv
        assert 2.0 * err_f - err_c == pytest.approx(0.0, abs=0.01 * abs(dv) + 1e-9), ((i + 1) * h, dv, err_c, err_f)
        assert abs(err_f) <= 0.75 * abs(err_c) + 1e-9  # what is left at dt really is O(dt)


def _flown_alt_loop(seconds, dt=0.002, events=(), record=None, **over):
    """The altitude law in the configuration that is flown (every default: identifier on, U1
    low-pass 4 Hz, switching term, dead-zone) on an exact vertical plant with a first-order rotor
    lag: ``m ddz = cc T - m g + F``, T the rotor thrust following U1 through the lag of the speed."""
    st = store(**over)
    v = Vehicle()
    alt = AltitudeAsmc(v.thrust_max, st, v.motor_tau)
    m, F = 0.486, 0.0
    z, dz = 1.0, 0.0
    cc = math.cos(0.05) * math.cos(-0.03)
    n = math.sqrt(m * G / cc / v.thrust_max)  # normalised rotor speed, hovering
    alt.reset(thrust=m * G / cc, cc=cc)
    alt.in_air = True
    lag = 1.0 - math.exp(-dt / v.motor_tau)
    a = 0.0
    events = sorted(events)
    for k in range(int(round(seconds / dt))):
        t = k * dt
        while events and events[0][0] <= t:
            m, F = events.pop(0)[1](m, F)
        u1 = alt.update(z, dz, 1.0, 0.0, 0.0, cc, dt, a)
        n += (math.sqrt(max(u1, 0.0) / v.thrust_max) - n) * lag
        T = v.thrust_max * n * n
        a = (cc * T + F) / m - G
        if record is not None:
            record(t, z, dz, alt, m, F, cc, T)
        z += dz * dt + 0.5 * a * dt * dt
        dz += a * dt
    return alt


def test_flown_altitude_loop_iss_bound_and_identifier_convergence():
    """The configuration that is flown does not cancel the mass term exactly (the estimates are
    identified, U1 is low-passed), so eq. (19)'s dV = -m K S^2 is replaced by the modular argument of
    docs/CONTROL.md: with Delta = cc T - (m w - F) what the plant receives beyond the ideal
    (true-parameter) control, ``m dS = -m K S - m eta sat(S/Phi) + Delta`` exactly, so
    V_S = m S^2 / 2 has ``dV_S = -m K S^2 - m eta S sat + S Delta``: input-to-state stable in Delta.
    Checked on every step (to the sampling's first order), and Delta -> 0 after a mass step and a
    force pulse because the identifier converges: the loop returns to S = 0."""
    rows = []

    def rec(t, z, dz, alt, m, F, cc, T):
        s = dz + alt.lam * (z - 1.0)
        x = s / alt.phi
        sat = max(-1.0, min(1.0, x))
        w = -alt.lam * dz - alt.K * s - alt.eta * sat + G
        rows.append((t, 0.5 * m * s * s, s, cc * T - (m * w - F), m, alt.K, alt.eta, sat, alt.m_hat, alt.f_hat, F))

    def heavier(m, F):
        return m + 0.2, F

    def push(m, F):
        return m, -1.5

    def release(m, F):
        return m, 0.0

    dt = 0.002
    _flown_alt_loop(9.0, dt, events=[(1.0, heavier), (5.0, push), (5.5, release)], record=rec)
    events = (1.0, 5.0, 5.5)
    for (t0, v0, s0, d0, m0, k, eta, _sat0, *_), (t1, v1, s1, d1, m1, *_r) in zip(rows, rows[1:]):
        if m1 != m0 or any(t0 - 2 * dt < te <= t1 + dt for te in events):
            continue  # the plant itself jumps here
        dv = (v1 - v0) / dt  # = m S_mid (S1 - S0) / dt exactly: compare at the midpoint
        sm, dm = 0.5 * (s0 + s1), 0.5 * (d0 + d1)
        bound = -m0 * k * sm * sm - m0 * eta * sm * max(-1.0, min(1.0, sm / 0.2)) + sm * dm
        scale = m0 * k * sm * sm + abs(sm * dm) + 1e-9
        assert dv == pytest.approx(bound, abs=0.02 * scale + 1e-7), (t0, dv, bound)
    after = [r for r in rows if 2.5 <= r[0] < 5.0 or 7.0 <= r[0]]
    assert max(abs(r[3]) for r in after) < 0.01 * 0.686 * G  # Delta -> 0: within 1 % of the weight
    assert max(abs(r[2]) for r in after) < 0.01  # S -> 0
    last = rows[-1]
    assert last[8] == pytest.approx(last[4], rel=0.005) and abs(last[9]) < 0.02  # m_hat, F_hat


def test_flown_identifier_lyapunov_function_never_increases_between_resets():
    """The identifier (a least-squares / Kalman estimate of beta = (1/m, (T0 + F)/m, -k_d/m)) has
    W = (beta - beta_hat)^T P^-1 (beta - beta_hat), which an exact measurement can only decrease
    (W_+ = W - eps^2 / (r^2 + phi^T P phi) with the prediction error eps, when the parameters are
    constant and their random walks off). Checked along the flown loop's noise-free mass step,
    between covariance resets and while no cap of P is active (caps and resets are the designed
    exceptions: they forget); the centring T0 moves with a consistent re-basing of beta and P, which
    leaves W unchanged."""
    import numpy as np
    seen = []

    def rec(t, z, dz, alt, m, F, cc, T):
        b_true = np.array([1.0 / m, (alt._t0 + F) / m, 0.0])
        b_hat = np.array([1.0 / alt.m_hat, (alt._t0 + alt.f_hat) / alt.m_hat, alt._b2])
        P = np.array([[alt._p11, alt._p12, alt._p13], [alt._p12, alt._p22, alt._p23],
                      [alt._p13, alt._p23, alt._p33]])
        e = b_true - b_hat
        capped = alt._p11 >= alt.id_pm * (1 - 1e-9) or alt._p22 >= alt.id_pf * (1 - 1e-9)
        seen.append((t, float(e @ np.linalg.solve(P, e)), alt.id_resets, capped, m))

    _flown_alt_loop(4.0, events=[(1.0, lambda m, F: (m + 0.2, F))], record=rec,
                    ASMC_ID_Q_M=0.0, ASMC_ID_Q_F=0.0, ASMC_ID_X_MIN=0.0)
    checked = 0
    for a, b in zip(seen, seen[1:]):
        if a[2] == b[2] and not a[3] and not b[3] and a[4] == b[4]:
            assert b[1] <= a[1] * (1 + 1e-6) + 1e-9, (a, b)
            checked += 1
    assert checked > 1000  # most of the flight was checked
    assert seen[-1][1] < 1e-3 * max(w for _, w, *_ in seen)  # and it really converged


def test_paper_regressor_lyapunov_derivative_is_minus_k_mhat_s2():
    """The paper's own law, selectable (ASMC_PAPER): eq. (20)'s regressor without -K S and no
    switching term. Its loop is m dS = -m_hat K S - m_tilde (ddz_d - lam de + g), so eq. (19)'s V has
    dV/dt = -K m_hat S^2 (not -m K S^2): a descent only while m_hat > 0. Checked with the same
    Richardson extrapolation as the exact law's test."""
    def rows(dt, seconds=2.0):
        st = store(ASMC_PAPER=1.0, ASMC_M_MIN=0.01, ASMC_M_MAX=10.0)
        m, gamma = 0.686, st.get("ASMC_GAMMA")
        out = []

        def rec(t, z, dz, alt):
            zd, dzd, _ = _traj(t + dt)
            s = (dz - dzd) + alt.lam * (z - zd)
            mt = m - alt.m_hat
            out.append((0.5 * m * s * s + mt * mt / (2.0 * gamma), -alt.K * alt.m_hat * s * s))

        _alt_loop(m, 0.486, seconds, dt, st, _traj, record=rec)
        return out

    h = 1e-4
    coarse, fine = rows(h), rows(h / 2)
    for i in range(99, len(coarse) - 1, 500):
        (v0, d0), (v1, d1) = coarse[i], coarse[i + 1]
        (w0, g0), (w1, g1) = fine[2 * i + 1], fine[2 * i + 3]
        dv = 0.5 * (g0 + g1)
        err_c = (v1 - v0) / h - 0.5 * (d0 + d1)
        err_f = (w1 - w0) / h - dv
        assert 2.0 * err_f - err_c == pytest.approx(0.0, abs=0.01 * abs(dv) + 1e-9), ((i + 1) * h, dv)


def test_mass_estimate_converges_and_dead_zone_bounds_the_bias():
    st = store()
    alt, z, _ = _alt_loop(0.686, 0.486, 8.0, 0.002, st, lambda t: (1.0, 0.0, 0.0))
    assert alt.m_hat == pytest.approx(0.686, rel=0.01)
    assert abs(z - 1.0) < 0.01
    # the dead-zone bias bound: |m_tilde| <= m (K + eta/Phi) S_dz / g
    bound = 0.686 * (st.get("ASMC_Z_K") + st.get("ASMC_Z_ETA") / st.get("ASMC_Z_PHI")) * st.get("ASMC_S_DZ") / G
    assert abs(alt.m_hat - 0.686) <= bound * 1.05


def test_projection_keeps_mass_in_bounds_under_heavy_noise():
    st = store(ASMC_GAMMA=1.0, ASMC_M_MIN=0.4, ASMC_M_MAX=0.6)
    seen = []
    alt, _, _ = _alt_loop(0.486, 0.486, 20.0, 0.002, st, lambda t: (1.0, 0.0, 0.0), noise=(0.5, 2.0),
                          seed=4, record=lambda t, z, dz, a: seen.append(a.m_hat))
    assert all(math.isfinite(m) and 0.4 <= m <= 0.6 for m in seen)
    assert min(seen) == 0.4 or max(seen) == 0.6  # the bounds were really exercised
    # default bounds, default gain, realistic-but-heavy noise: stays in bounds too
    st = store()
    seen.clear()
    _alt_loop(0.486, 0.486, 20.0, 0.002, st, lambda t: (1.0, 0.0, 0.0), noise=(0.2, 0.5), seed=5,
              record=lambda t, z, dz, a: seen.append(a.m_hat))
    assert all(st.get("ASMC_M_MIN") <= m <= st.get("ASMC_M_MAX") for m in seen)


def test_adaptation_frozen_in_dead_zone_saturation_and_when_disabled():
    st = store(ASMC_S_DZ=0.05)
    alt = AltitudeAsmc(Vehicle().thrust_max, st)
    m0 = alt.m_hat
    alt.update(1.0, 0.0, 1.0 + 0.01, 0.0, 0.0, 1.0, 0.002)  # S = -0.03: inside the dead-zone
    assert alt.m_hat == m0 and not alt.adapting
    alt.update(1.0, 0.0, 1.2, 0.0, 0.0, 1.0, 0.002)  # S = -0.6: adapts (m_hat grows)
    assert alt.m_hat > m0 and alt.adapting
    m1 = alt.m_hat
    alt.update(-50.0, -20.0, 1.0, 0.0, 0.0, 1.0, 0.002)  # U1 saturated at thrust_max
    assert alt.u1_sat and alt.m_hat == m1
    alt.update(1.0, 0.0, 1.2, 0.0, 0.0, 0.3, 0.002)  # tilt beyond the compensation clamp
    assert alt.tilt_clamped and alt.m_hat == m1
    alt.thrust_limited = True  # mixer cut the collective
    alt.update(1.0, 0.0, 1.2, 0.0, 0.0, 1.0, 0.002)
    assert alt.m_hat == m1
    alt.thrust_limited = False
    alt.adapt_enabled = False  # on the ground / disarmed
    alt.update(1.0, 0.0, 1.2, 0.0, 0.0, 1.0, 0.002)
    assert alt.m_hat == m1
    assert 1.0 / 0.5 * alt.m_hat * alt.w >= alt.u1 - 1e-12  # 1/(cos cos) capped at 1/COS_TILT_MIN


# ------------------------------------------------------------------------------------------
# the benchmark case on the test model: +0.2 kg at 2 s while hovering at 1 m
# Targets (docs/BENCHMARKS.md, from the issues): dip at most 0.15 m and at most half the PID's; m_hat
# within 2 % at most 1.5 s after the change. Defaults measured here: dip 0.110 m (PID 0.617 m), m_hat
# within 2 % 0.89 s after the step, the same at 250, 500 and 1000 Hz and for '+' and X.
DIP_MAX = 0.15
T2PCT_MAX = 1.5


def _mass_step(ctrl, geometry="plus", rate=500.0):
    def add(q):
        q.m += 0.2
    return fly(ctrl, Setpoint(x=0.0, y=0.0, z=-1.0, yaw=0.0), 6.0, geometry=geometry, rate=rate,
               events=[(2.0, add)])


def _dip_and_t2pct(log, t_step=2.0):
    after = [r for r in log if r[0] >= t_step]
    dip = max(abs(r[1] - r[2]) for r in after)
    out = [r[0] for r in after if abs(r[3] - r[4]) / r[4] >= 0.02]
    return dip, (out[-1] - t_step if out else 0.0)


@pytest.mark.parametrize("geometry", GEOMS)
def test_mass_step_asmc_meets_the_benchmark_target(geometry):
    _, ch, log = _mass_step(0, geometry)
    dip, t2 = _dip_and_t2pct(log)
    assert dip <= DIP_MAX, dip
    assert t2 <= T2PCT_MAX, "m_hat not within 2 % 1.5 s after the step"
    _, _, log_pid = _mass_step(1, geometry)
    dip_pid = max(abs(r[1] - r[2]) for r in log_pid if r[0] >= 2.0)
    assert dip <= 0.5 * dip_pid, (dip, dip_pid)
    assert ch.ctrl.mass_hat == pytest.approx(0.686, rel=0.01)


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_mass_step_any_rate(rate):
    _, ch, log = _mass_step(0, rate=rate)
    dip, t2 = _dip_and_t2pct(log)
    assert dip <= DIP_MAX and t2 <= T2PCT_MAX, (dip, t2)
    assert ch.ctrl.mass_hat == pytest.approx(0.686, rel=0.02)


# ------------------------------------------------------------------------------------------
# 6-DOF flights
@pytest.mark.parametrize("geometry", GEOMS)
@pytest.mark.parametrize("ctrl", [0, 1])
def test_three_axis_step_and_yaw(ctrl, geometry):
    sp = Setpoint(x=4.0, y=-3.0, z=-3.0, yaw=2.5)
    tilt_max = math.radians(store().get("MPC_TILTMAX_AIR"))
    worst = [0.0]

    def watch(t, q, ch):
        worst[0] = max(worst[0], math.hypot(q.roll, q.pitch))

    q, ch, log = fly(ctrl, sp, 14.0, geometry=geometry, on_step=watch)
    assert (q.x, q.y, -q.z) == pytest.approx((4.0, -3.0, 3.0), abs=0.05)
    assert abs(wrap_pi(q.yaw - 2.5)) < 0.02
    assert worst[0] < tilt_max + math.radians(3)
    if ctrl == 0:  # the ASMC tracks its own reference tightly
        assert max(abs(r[1] - r[2]) for r in log) < 0.02


def test_pid_baseline_hovers():
    q, ch, log = fly(1, Setpoint(x=0.0, y=0.0, z=-1.0, yaw=0.0), 8.0)
    assert all(abs(r[1] - 1.0) < 0.02 for r in log)
    assert ch.ctrl.mass_hat == pytest.approx(0.486)
    assert (q.x, q.y) == pytest.approx((0.0, 0.0), abs=1e-3)


def test_pid_with_wrong_hover_thrust_recovers_by_integrator():
    st = store(MPC_THR_HOVER=0.4)  # 20 % low
    q, ch, log = fly(1, Setpoint(x=0.0, y=0.0, z=-1.0, yaw=0.0), 12.0, st=st)
    assert abs(log[-1][1] - 1.0) < 0.02


def test_position_loop_signs_and_tilt_limit():
    st = store()
    c = AsmcController(Vehicle(), st)
    est = StateEstimate(z=-1.0)
    c.reset(est)
    ref = Reference(x=0.5, z=-1.0)  # target ahead (north): nose down
    c.update(est, ref, 0.002)
    assert c.pitch_c < 0.0 and abs(c.roll_c) < 1e-12
    c.reset(est)  # (the horizontal integral remembers the first case)
    ref = Reference(y=0.5, z=-1.0)  # target right (east): roll right
    c.update(est, ref, 0.002)
    assert c.roll_c > 0.0 and abs(c.pitch_c) < 1e-12
    ref = Reference(x=1e4, y=1e4, z=-1.0)
    c.update(est, ref, 0.002)
    tilt = math.acos(math.cos(c.roll_c) * math.cos(c.pitch_c))
    assert tilt <= math.radians(st.get("MPC_TILTMAX_AIR")) + 1e-9 and c.tilt_limited
    # heading rotates the commands: facing east, a north target is a roll left
    r, p, _ = accel_to_attitude(1.0, 0.0, G, math.pi / 2, 1.0)
    assert r < 0.0 and abs(p) < 1e-12


def test_attitude_smc_tracks_and_is_sign_invariant():
    st = store()
    v = Vehicle()
    c = AsmcController(v, st)
    est = StateEstimate(z=-1.0)
    c.reset(est)
    ref = Reference(z=-1.0)
    for sgn in (1.0, -1.0):
        est.roll, est.pitch, est.yaw = 0.1 * sgn, -0.05 * sgn, 0.2 * sgn
        c.reset(StateEstimate(z=-1.0))
        w = c.update(est, ref, 0.002)
        assert w.tx * sgn < 0.0 and w.ty * sgn > 0.0 and w.tz * sgn < 0.0


# ------------------------------------------------------------------------------------------
# NaN / Inf never reach the motors
EST_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
REF_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate", "yaw_acc")


@pytest.mark.parametrize("cls", [AsmcController, PidController])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_estimate_or_reference_never_reaches_the_motors(cls, bad):
    v = Vehicle()
    c = cls(v, store())
    mx = Mixer(v)
    u = [0.0] * 4
    est = StateEstimate(z=-1.0)
    c.reset(est)
    ref = Reference(z=-1.0)
    for _ in range(50):
        c.update(est, ref, 0.002)
    m0 = c.mass_hat
    good = c.update(est, ref, 0.002)
    good = (good.thrust, good.tx, good.ty, good.tz)
    for obj, fields in ((est, EST_FIELDS), (ref, REF_FIELDS)):
        for f in fields:
            old = getattr(obj, f)
            setattr(obj, f, bad)
            w = c.update(est, ref, 0.002)
            mx.mix(w, u)
            assert all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in u), (f, u)
            assert c.input_fault and (w.thrust, w.tx, w.ty, w.tz) == pytest.approx(good)
            setattr(obj, f, old)
    for d in (bad, 0.0, -0.002):
        c.update(est, ref, d)
        assert c.input_fault
    assert c.mass_hat == m0
    w = c.update(est, ref, 0.002)
    assert not c.input_fault and math.isfinite(w.thrust)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_chain_with_poisoned_setpoint_and_estimate_keeps_motors_finite(bad):
    v = Vehicle()
    ch = ControlChain(v, store())
    q = Quad6(v).hover(-1.0)
    est = q.estimate(StateEstimate())
    ch.control(Setpoint(idle=True), est, 0.002, True)
    rnd = random.Random(1)
    for k in range(1500):
        q.estimate(est)
        sp = Setpoint(x=0.0, y=0.0, z=-1.0, yaw=0.0)
        if k > 300 and k % 5 == 0:
            setattr(sp, rnd.choice(("x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate", "max_speed_xy")), bad)
        if k > 300 and k % 13 == 0:
            setattr(est, rnd.choice(EST_FIELDS), bad)
        u = ch.control(sp, est, 0.002, True)
        assert all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in u)
        r = ch.ref
        assert all(math.isfinite(getattr(r, f)) for f in REF_FIELDS)
        q.step(u, 0.002)
    assert abs(-q.z - 1.0) < 0.1


# ------------------------------------------------------------------------------------------
# reference generator
def _ref_run(sp, seconds=30.0, dt=0.004, est=None, st=None):
    rg = ReferenceGenerator(st or store())
    est = est or StateEstimate()
    rg.reset(est)
    out = []
    for _k in range(int(seconds / dt)):
        r = rg.update(sp, est, dt)
        out.append((r.x, r.y, r.z, r.vx, r.vy, r.vz, r.ax, r.ay, r.az, r.yaw, r.yaw_rate, r.yaw_acc))
    return rg, out


@pytest.mark.parametrize("step", [0.05, 1.0, 4.0, 25.0, -0.05, -1.0, -4.0, -25.0])
def test_refgen_z_step_no_overshoot_and_limits(step):
    st = store()
    _, out = _ref_run(Setpoint(x=0.0, y=0.0, z=step, yaw=0.0), st=st)
    zs = [o[2] for o in out]
    sgn = 1.0 if step > 0 else -1.0
    assert max((z - step) * sgn for z in zs) <= 1e-12  # never beyond the target
    assert all(b * sgn >= a * sgn - 1e-12 for a, b in zip(zs, zs[1:]))  # monotone
    assert zs[-1] == pytest.approx(step, abs=1e-6)
    assert min(o[5] for o in out) >= -st.get("MPC_Z_VEL_MAX_UP") * 1.001
    assert max(o[5] for o in out) <= st.get("MPC_Z_VEL_MAX_DN") * 1.001
    assert min(o[8] for o in out) >= -st.get("MPC_ACC_UP_MAX") * 1.01
    assert max(o[8] for o in out) <= st.get("MPC_ACC_DOWN_MAX") * 1.01
    jerk = max(abs(b[8] - a[8]) / 0.004 for a, b in zip(out, out[1:]))
    assert jerk <= st.get("MPC_JERK_AUTO") * 1.05
    assert zs[0] != step  # smooth, not a step


@pytest.mark.parametrize("tx,ty", [(0.3, 0.1), (5.0, -2.0), (40.0, 30.0)])
def test_refgen_xy_straight_line_no_overshoot_and_limits(tx, ty):
    st = store()
    _, out = _ref_run(Setpoint(x=tx, y=ty, z=0.0, yaw=0.0), seconds=40.0, st=st)
    d = math.hypot(tx, ty)
    along = [(o[0] * tx + o[1] * ty) / d for o in out]
    assert max(along) <= d + 1e-9
    assert all(abs(o[0] * ty - o[1] * tx) / d < 1e-9 for o in out)  # on the straight line
    assert max(math.hypot(o[3], o[4]) for o in out) <= st.get("MPC_XY_VEL_MAX") * 1.001
    assert max(math.hypot(o[6], o[7]) for o in out) <= st.get("MPC_ACC_HOR") * 1.01
    assert (out[-1][0], out[-1][1]) == pytest.approx((tx, ty), abs=1e-6)
    # a per-leg speed limit (DO_CHANGE_SPEED) is honoured
    _, out = _ref_run(Setpoint(x=tx, y=ty, z=0.0, yaw=0.0, max_speed_xy=1.0), seconds=5.0)
    assert max(math.hypot(o[3], o[4]) for o in out) <= 1.001


def test_refgen_yaw_wraps_the_short_way_and_nan_holds():
    est = StateEstimate(yaw=3.0)
    _, out = _ref_run(Setpoint(x=0.0, y=0.0, z=0.0, yaw=-3.0), seconds=10.0, est=est)
    assert all(o[10] >= -1e-12 for o in out)  # +0.28 rad through pi, not -6 rad
    assert all(-math.pi <= o[9] <= math.pi for o in out)
    assert out[-1][9] == pytest.approx(-3.0, abs=1e-6)
    assert max(o[10] for o in out) <= math.radians(store().get("MPC_YAWRAUTO_MAX")) * 1.001
    # NaN yaw: hold the heading it has
    est = StateEstimate(yaw=1.2)
    _, out = _ref_run(Setpoint(x=0.0, y=0.0, z=0.0), seconds=3.0, est=est)
    assert all(o[9] == pytest.approx(1.2) for o in out)


def test_refgen_nan_position_is_velocity_control():
    st = store()
    rg, out = _ref_run(Setpoint(vx=1.0, vy=float("nan"), vz=-0.5, yaw=0.0), seconds=10.0, st=st)
    assert out[-1][3] == pytest.approx(1.0, abs=1e-3) and out[-1][5] == pytest.approx(-0.5, abs=1e-3)
    assert out[-1][0] > 7.0 and out[-1][2] < -3.5 and abs(out[-1][1]) < 1e-12
    # too fast a command is limited
    _, out = _ref_run(Setpoint(vz=-50.0), seconds=6.0, st=st)
    assert min(o[5] for o in out) >= -st.get("MPC_Z_VEL_MAX_UP") * 1.001
    # back to a position target: continues smoothly from where it is, comes back, no jump
    rg, out = _ref_run(Setpoint(vx=2.0), seconds=3.0)
    x0 = rg.ref.x
    r = rg.update(Setpoint(x=0.0, y=0.0, z=0.0), StateEstimate(), 0.004)
    assert abs(r.x - x0) < 0.01


def test_refgen_reset_starts_at_the_current_state():
    est = StateEstimate(x=1.0, y=-2.0, z=-3.0, vx=0.5, vy=0.0, vz=-0.2, yaw=0.7, r=0.1)
    rg = ReferenceGenerator(store())
    r = rg.reset(est)
    assert (r.x, r.y, r.z, r.vx, r.vz, r.yaw, r.yaw_rate) == pytest.approx((1.0, -2.0, -3.0, 0.5, -0.2, 0.7, 0.1))
    assert (r.ax, r.ay, r.az, r.yaw_acc) == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-12)
    r = rg.update(Setpoint(), est, 0.004)  # hold: brake from the current velocity, no jump
    assert abs(r.x - 1.0) < 0.01 and abs(r.vx - 0.5) < 0.05
    # idle keeps it glued to the estimate
    est.z = -0.1
    r = rg.update(Setpoint(idle=True), est, 0.004)
    assert r.z == -0.1


# ------------------------------------------------------------------------------------------
# bumpless parameter changes and controller hand-over
def _max_thrust_step(changes, ctrl=0, t_change=3.0, gain_tau=None):
    # the mass step below only makes S != 0 for the gains to act on; the identifier's own (fast)
    # reaction to that jump would dominate the thrust steps, so it is off: the gain slew is tested
    st = store(ASMC_ID_EN=0.0)
    if gain_tau is not None:
        st.set("FC_GAIN_TAU", gain_tau)
    steps = []
    prev = [None]

    def watch(t, q, ch):
        if abs(t - t_change) < 1e-9:
            for k, v in changes.items():
                st.set(k, v)
        th = ch.ctrl.wrench.thrust
        if prev[0] is not None and t_change - 0.5 <= t <= t_change + 2.0:
            steps.append((t, abs(th - prev[0])))
        prev[0] = th

    def add(q):
        q.m += 0.15  # something for the gains to act on (S != 0)

    fly(ctrl, Setpoint(x=0.3, y=0.0, z=-1.5, yaw=0.3), 5.0, st=st, on_step=watch,
        events=[(t_change - 0.1, add)])
    before = max(d for t, d in steps if t < t_change)
    after = max(d for t, d in steps if t >= t_change)
    return before, after


_DEF = {p.name: p.default for p in PARAMS}


@pytest.mark.parametrize("ctrl,changes", [
    # relative to the defaults (the altitude gains 2.5x / 3x, eta 5x), so the check does not depend
    # on the tuning: the steps after the change are those of a stiffer loop, not a bump
    (0, {"ASMC_Z_K": 2.5 * _DEF["ASMC_Z_K"], "ASMC_Z_LAM": 3.0 * _DEF["ASMC_Z_LAM"],
         "ASMC_Z_ETA": 5.0 * _DEF["ASMC_Z_ETA"]}),
    (1, {"MPC_Z_VEL_P_ACC": 10.0, "MPC_Z_P": 2.0}),
    (1, {"MPC_THR_HOVER": 0.6}),
])
def test_parameter_change_in_flight_is_bumpless(ctrl, changes):
    before, after = _max_thrust_step(changes, ctrl)
    assert after <= max(2.0 * before, 0.01), (before, after)
    if ctrl == 0:  # the check has teeth: the same change applied at once (FC_GAIN_TAU = 0) fails it
        before0, after0 = _max_thrust_step(changes, ctrl, gain_tau=0.0)
        assert after0 > 2.0 * before0, (before0, after0)


def test_gain_change_takes_effect_and_snaps_on_reset():
    st = store()
    c = AsmcController(Vehicle(), st)
    est = StateEstimate(z=-1.0)
    ref = Reference(z=-1.2)
    c.reset(est)
    c.update(est, ref, 0.002)
    st.set("ASMC_Z_K", 16.0)
    assert c.alt.K < 16.0
    for _ in range(5000):  # 10 s = 20 tau
        c.update(est, ref, 0.002)
    assert c.alt.K == pytest.approx(16.0)
    st.set("ASMC_Z_K", 4.0)
    c.reset(est)
    assert c.alt.K == 4.0
    st.set("ASMC_Z_K", 5.0)  # while not running: at once
    assert c.alt.K == 5.0


def test_switching_controller_in_flight_is_bumpless():
    st = store()
    ths = []

    def watch(t, q, ch):
        if abs(t - 3.0) < 1e-9:
            st.set("FC_CTRL", 1)
        if abs(t - 6.0) < 1e-9:
            st.set("FC_CTRL", 0)
        ths.append((t, ch.ctrl.wrench.thrust, ch.ctrl.name))

    q, ch, log = fly(0, Setpoint(x=0.0, y=0.0, z=-1.0, yaw=0.0), 8.0, st=st, on_step=watch)
    names = {n for _, _, n in ths}
    assert names == {"asmc", "pid"}
    jumps = [abs(b[1] - a[1]) for a, b in zip(ths, ths[1:])]
    assert max(jumps) < 0.02
    assert abs(-q.z - 1.0) < 0.01


# ------------------------------------------------------------------------------------------
def test_per_step_cost_is_small():
    """Reports refgen+controller+mixer per step (the figures are the benchmarks', docs/CONTROL.md:
    no timing assertion on a shared machine); asserts the step stays in plain Python floats."""
    v = Vehicle()
    for ctrl in (0, 1):
        ch = ControlChain(v, store(FC_CTRL=ctrl))
        q = Quad6(v).hover(-1.0)
        est = q.estimate(StateEstimate())
        ch.control(Setpoint(idle=True), est, 0.002, True)
        sp = Setpoint(x=30.0, y=-20.0, z=-15.0, yaw=3.0)
        best = 1e9
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(2000):
                ch.control(sp, est, 0.002, True)
            best = min(best, (time.perf_counter() - t0) / 2000)
        print(f"ControlChain.control (FC_CTRL={ctrl}): {best * 1e6:.1f} us")
        cmd = ch.control(sp, est, 0.002, True)
        assert all(type(u) is float for u in cmd), [type(u) for u in cmd]  # no numpy scalars
