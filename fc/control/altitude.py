"""Altitude adaptive sliding-mode controller with online mass estimation: the paper's eq. (9)-(20).

**The one frame conversion of fc.control** (the paper's z axis points up; everything outside this
module is NED)::

    z_up = -z_ned,   dz_up = -vz_ned,   ddz_up = -az_ned          (see :func:`ned_to_up`)

Law (PAPER-NOTES, with the robust switching term and the exact regressor)::

    e  = z - z_d,   de = dz - dz_d,   S = de + lam e                                   (10)-(11)
    w  = ddz_d - lam de - K S - eta sat(S / Phi) + g                                   (16)
    U1 = m_hat w / (cos(phi) cos(theta))                                               (17)
    dm_hat = -gamma S w                                                                 (20)*

With the true plant ``m ddz = cos(phi)cos(theta) U1 - m g`` the closed loop is
``m dS = -m K S - m eta sat(S/Phi) - m_tilde w`` (m_tilde = m - m_hat) and
``V = m S^2/2 + m_tilde^2/(2 gamma)`` (19) gives ``dV = -m K S^2 - m eta S sat(S/Phi) <= 0``
exactly. (*) The paper's (20) uses ``ddz_d - lam de + g`` as regressor (it drops ``-K S``); its loop
is then ``m dS = -m_hat K S - m_tilde (ddz_d - lam de + g)`` and ``dV = -K m_hat S^2``, which is a
descent only while m_hat > 0. The regressor here is the very ``w`` that multiplies m_hat in U1.

Robustness modifications (each one freezes dm_hat, never changes its sign):
  * projection: m_hat is kept in [ASMC_M_MIN, ASMC_M_MAX] (clamp after the Euler step);
  * dead-zone: no adaptation while |S| < ASMC_S_DZ (noise alone cannot make m_hat drift);
  * anti-windup: no adaptation while U1 is clamped, the tilt compensation is clamped, or the
    caller reports that the mixer cut the collective (``thrust_limited``): the plant is then not
    receiving ``m_hat w / cc`` and the gradient would be wrong;
  * ``adapt_enabled`` (set by the core): False while disarmed / on the ground, where the ground
    reaction would be learnt as mass;
  * ground spool-up (identifier on, below ID_IN_AIR_M, the reference above and the vehicle not
    rising): m_hat grows at SPOOL_RATE, so a vehicle heavier than its guess (whose first U1 is
    below its weight) still lifts off; the identifier corrects any excess once in the air.

Output filter: ``ASMC_U1_LPF`` (Hz) low-passes the commanded U1 (first order). The altitude
observer's injection ``alpha sqrt|e| sgn e`` makes the estimated z wander at every baro sample; the
law's stiffness on z, about m (lam K + eta lam / Phi) (3.5 N/m with the defaults lam 1.2, K 5; it
was 13 N/m at lam 3, K 8), passes that wander to the motors as U1 chatter (``u1_tv``). The gains are
the main lever (docs/CONTROL.md, "Retuned on the full loop"); at 4 Hz, against a loop near 1 Hz, the
filter removes the high-frequency rest for a few degrees of phase. 0 turns it off (the exact law, as
in the Lyapunov tests).

The tilt compensation ``1 / (cos(phi) cos(theta))`` uses the estimated attitude with
``cos(phi) cos(theta) >= COS_TILT_MIN`` (60 degrees), so it stays finite.
"""
from __future__ import annotations

import math

from fc.geometry import G
from fc.params import ParamDef

from ._tunable import Tunable

COS_TILT_MIN = 0.5  # the tilt compensation saturates beyond 60 degrees of tilt

PARAMS = [
    ParamDef("ASMC_Z_LAM", 1.2, 0.1, 20.0, "1/s", "altitude sliding surface slope lambda_z: S = de + lam e"),
    ParamDef("ASMC_Z_K", 5.0, 0.1, 50.0, "1/s", "altitude reaching gain K: dS = -K S"),
    ParamDef("ASMC_Z_ETA", 0.2, 0.0, 5.0, "m/s^2", "altitude switching gain eta (-eta sat(S/Phi))"),
    ParamDef("ASMC_Z_PHI", 0.2, 0.005, 5.0, "m/s", "altitude boundary-layer width Phi of sat(S/Phi)"),
    ParamDef("ASMC_GAMMA", 0.15, 0.0, 2.0, "kg s^2/m^2", "mass adaptation gain gamma: dm_hat = -gamma S w"),
    ParamDef("ASMC_M0", 0.486, 0.05, 10.0, "kg", "initial mass guess m_hat(0) (Table I: 0.486)"),
    ParamDef("ASMC_M_MIN", 0.1, 0.01, 10.0, "kg", "lower projection bound of m_hat"),
    ParamDef("ASMC_M_MAX", 2.0, 0.01, 10.0, "kg", "upper projection bound of m_hat"),
    ParamDef("ASMC_S_DZ", 0.005, 0.0, 1.0, "m/s", "adaptation dead-zone: m_hat frozen while |S| < S_dz"),
    ParamDef("ASMC_U1_LPF", 4.0, 0.0, 100.0, "Hz",
             "first-order low-pass on the commanded U1 (0 = off): keeps observer noise off the motors"),
    ParamDef("MPC_THR_MIN", 0.12, 0.0, 0.5, "",
             "minimum collective thrust in flight, fraction of thrust_max (keeps attitude authority)"),
    ParamDef("ASMC_ID_EN", 1.0, 0.0, 1.0, "",
             "1: identify the mass and an additive vertical force F from the accelerometer (U1 = (m_hat w - F_hat)/cc); "
             "0: the mass adaptation of eq. (20) alone, F_hat = 0"),
    ParamDef("ASMC_ID_R", 0.1, 0.005, 5.0, "m/s^2",
             "identifier: least standard deviation of the vertical acceleration measurement (more is learnt from the residuals)"),
    ParamDef("ASMC_ID_Q_M", 1e-4, 0.0, 1.0, "1/(kg^2 s)", "identifier: random-walk rate of 1/m (how fast a mass may drift)"),
    ParamDef("ASMC_ID_Q_F", 0.001, 0.0, 100.0, "m^2/s^5",
             "identifier: random-walk rate of (T0 + F)/m (how fast a force or an accelerometer offset may drift)"),
    ParamDef("ASMC_ID_GATE", 5.0, 1.0, 50.0, "SD",
             "identifier: innovation gate; 3 samples in a row beyond it (a jump of mass or force) reset its covariance"),
    ParamDef("ASMC_ID_P_M", 0.5, 1e-6, 10.0, "1/kg^2", "identifier: variance of 1/m after a reset (the prior on a new mass)"),
    ParamDef("ASMC_ID_P_F", 10.0, 1e-4, 1000.0, "m^2/s^4", "identifier: variance of F/m after a reset"),
    ParamDef("ASMC_ID_TRACK", 0.0, 0.0, 100.0, "",
             "identifier: weight of the tracking-error gradient (the S term of eq. 20) applied through its covariance (composite adaptation)"),
    ParamDef("ASMC_F_MAX", 5.0, 0.0, 50.0, "N", "bound of the additive vertical force estimate |F_hat|"),
    ParamDef("ASMC_ID_X_MIN", 0.1, 0.0, 5.0, "N",
             "identifier: the mass is identified only from thrust variations (T - T0) at least this large"),
    ParamDef("ASMC_PAPER", 0.0, 0.0, 1.0, "",
             "1: the paper's law as written: eq. (20)'s regressor (without -K S), no switching term, "
             "no projection or dead-zone, no output filter, no identifier (the asmc_paper controller)"),
]
ID_IN_AIR_M = 0.15  # m above home: the identifier starts once this high (the ground reaction is not flight)
SPOOL_RATE = 0.5  # 1/s: ground spool-up, m_hat grows by this fraction of itself per second (x1.65 a second)
SPOOL_E_M = 0.1  # m: ... while the reference is this far above the vehicle
SPOOL_VZ_M_S = 0.1  # m/s: ... and the vehicle rises slower than this
ID_REJECTS = 2  # consecutive gated updates that mean a jump (mass or force) and reset the covariance
ID_PERIOD_S = 0.01  # s: the identifier fuses the means of this long (100 Hz, as PX4's estimator)
ID_T0_TAU_S = 2.0  # s: the identifier's centring thrust T0 is a low-pass of the thrust with this time constant
ID_R_TAU_S = 5.0  # s: the identifier learns its measurement variance from the innovations over this time
ID_P_D = 0.1  # 1/s^2: prior variance (and cap) of -k_d/m, the linear vertical drag per mass
ID_Q_D = 1e-4  # 1/s^3: its random-walk rate
ID_B2_MAX = 2.0  # 1/s: bound of |k_d/m|


def ned_to_up(z_ned: float, vz_ned: float, az_ned: float) -> tuple[float, float, float]:
    """The frame conversion of the altitude law: NED down -> the paper's z up."""
    return -z_ned, -vz_ned, -az_ned


class AltitudeAsmc(Tunable):
    """Altitude ASMC. ``update(z, dz, z_d, dz_d, ddz_d, cc, dt) -> U1`` with z-up arguments.

    Attributes for logs: ``s`` (S_z), ``e`` (e_z), ``w`` (regressor), ``u1``, ``m_hat``,
    ``f_hat`` (additive vertical force estimate, N, up), ``dm_hat`` (kg/s), ``adapting`` (bool),
    ``u1_sat``, ``tilt_clamped``, ``in_air``, ``id_resets``, ``id_eps`` (the identifier's last
    prediction error, m/s^2).
    """

    _BIND = (
        ("ASMC_Z_LAM", "lam", 1.0, True),
        ("ASMC_Z_K", "K", 1.0, True),
        ("ASMC_Z_ETA", "eta", 1.0, True),
        ("ASMC_Z_PHI", "phi", 1.0, True),
        ("ASMC_GAMMA", "gamma", 1.0, True),
        ("ASMC_M0", "m0", 1.0, False),
        ("ASMC_M_MIN", "m_min", 1.0, False),
        ("ASMC_M_MAX", "m_max", 1.0, False),
        ("ASMC_S_DZ", "s_dz", 1.0, False),
        ("MPC_THR_MIN", "thr_min", 1.0, False),
        ("ASMC_U1_LPF", "u1_lpf_hz", 1.0, False),
        ("ASMC_ID_EN", "id_en_p", 1.0, False),
        ("ASMC_ID_R", "id_r", 1.0, False),
        ("ASMC_ID_Q_M", "id_qm", 1.0, False),
        ("ASMC_ID_Q_F", "id_qf", 1.0, False),
        ("ASMC_ID_GATE", "id_gate", 1.0, False),
        ("ASMC_ID_P_M", "id_pm", 1.0, False),
        ("ASMC_ID_P_F", "id_pf", 1.0, False),
        ("ASMC_ID_TRACK", "id_track", 1.0, False),
        ("ASMC_F_MAX", "f_max", 1.0, False),
        ("ASMC_ID_X_MIN", "id_xmin", 1.0, False),
        ("ASMC_PAPER", "paper_p", 1.0, False),
    )

    def __init__(self, thrust_max: float, store, motor_tau: float = 0.02):
        self.thrust_max = thrust_max
        self.m_hat = 0.0  # (set from ASMC_M0 below, once the bounds are bound)
        self.motor_tau = motor_tau
        self.f_hat = 0.0
        self.kd_hat = 0.0
        self._dz_prev = 0.0
        self._a_last = math.nan
        self._bind_params(store)
        self.m_hat = self._project(self.m0)
        self._id_reset_state()
        self.adapt_enabled = True
        self.thrust_limited = False  # set by the caller from the mixer (collective cut last step)
        self.s = self.e = self.de = 0.0
        self.w = G
        self.u1 = self.m_hat * G
        self.dm_hat = 0.0
        self.adapting = False
        self.u1_sat = False
        self.tilt_clamped = False

    def _derive(self) -> None:
        lo, hi = self.m_min, self.m_max
        if lo > hi:  # mis-ordered bounds: use them sorted rather than refuse to fly
            lo, hi = hi, lo
        self._lo = lo
        self._hi = hi
        self._inv_phi = 1.0 / self.phi
        self._u1_min = self.thr_min * self.thrust_max
        self.paper = self.paper_p >= 0.5
        # the paper as written: no output filter, no identifier (and, in update: no switching term,
        # eq. (20)'s regressor, no projection or dead-zone)
        self._u1_tau = (1.0 / (6.283185307179586 * self.u1_lpf_hz)
                        if self.u1_lpf_hz > 0.0 and not self.paper else 0.0)
        self.id_en = self.id_en_p >= 0.5 and not self.paper
        self._r2 = self.id_r * self.id_r
        self._gate2 = self.id_gate * self.id_gate
        self._dt_id = -1.0  # recompute the per-step factors
        self.m_hat = self._project(self.m_hat)
        if not self.id_en:
            self.f_hat = 0.0
            self.kd_hat = 0.0

    def _id_reset_state(self) -> None:
        """The identifier's covariance back to its prior (after a reset of the estimates)."""
        self._t_act = self.m_hat * G  # the thrust acting (U1 through the motor lag), N
        self._n_act = math.sqrt(self._t_act / self.thrust_max)  # normalised rotor speed acting
        self._t0 = self._t_act  # the identifier's centring thrust (a slow low-pass of T), N
        self._id_prior(self._t0)
        self._p33 = ID_P_D
        self._b2 = 0.0  # -k_d / m, 1/s
        self.kd_hat = 0.0  # identified linear vertical drag, N/(m/s)
        self._n_rej = 0
        self._pinned = False  # the mass estimate sits on a projection bound
        self._acc_x = self._acc_y = self._acc_v = self._acc_t = 0.0  # sums over the ID period
        self._acc_n = 0
        self._r2_lp = self.id_r * self.id_r
        self.in_air = False
        self.id_resets = 0
        self.id_eps = 0.0

    def _id_prior(self, t0: float) -> None:
        """The identifier's covariance of (1/m, c, -k_d/m) at its prior, centred on ``t0`` (N): the
        mass and the force independent and unknown (variances ASMC_ID_P_M of 1/m, ASMC_ID_P_F of
        F/m), so the intercept ``c = (T0 + F)/m`` is correlated with 1/m (cov T0 P_M). A
        diagonal prior (what the identifier had) said "an offset at the centring thrust is a
        force": at a lift-off 66-92 % heavier than the guess, F_hat ran to its bound and 1/m with it
        (3 crashes in 1000 flights of campaigns/paper_robustness.toml)."""
        pm = self.id_pm
        self._p11 = pm
        self._p12 = t0 * pm
        self._p13 = 0.0
        self._p22 = t0 * t0 * pm + self.id_pf
        self._p23 = 0.0

    def _id_start(self, thrust_v: float) -> None:
        """The identifier's first sample in the air (``thrust_v``, N, the vertical thrust acting):
        centred on it, at its prior (m_hat and F_hat as they are: the spool-up's mass, no force)."""
        self._t0 = thrust_v
        self._id_prior(thrust_v)
        self._n_rej = 0

    def _project(self, m: float) -> float:
        lo, hi = self.m_min, self.m_max
        if lo > hi:
            lo, hi = hi, lo
        return lo if m < lo else (hi if m > hi else m)

    def reset(self, keep_mass: bool = False, thrust: float | None = None, cc: float = 1.0) -> None:
        """Zero the surface; m_hat back to ASMC_M0 unless ``keep_mass``. With ``thrust`` (N) the
        estimate is initialised so that U1 = thrust at zero error (bumpless hand-over)."""
        self._snap_gains()
        self._running = False
        if thrust is not None and thrust - thrust == 0.0:
            cc = max(cc, COS_TILT_MIN)
            self.m_hat = self._project(thrust * cc / G)
            self.f_hat = 0.0
            self._id_reset_state()
        elif not keep_mass:
            self.m_hat = self._project(self.m0)
            self.f_hat = 0.0
            self._id_reset_state()
        self.in_air = False  # (landed / on the ground: the identifier waits for the next climb)
        self.s = self.e = self.de = 0.0
        self.w = G
        self.dm_hat = 0.0
        self.adapting = False
        cc = max(cc, COS_TILT_MIN)
        self.u1 = (self.m_hat * G - self.f_hat) / cc
        self._t_act = self.u1
        self._n_act = math.sqrt(max(self.u1, 0.0) / self.thrust_max)
        self._t0 = self._t_act

    def update(self, z: float, dz: float, zd: float, dzd: float, ddzd: float, cc: float, dt: float,
               a_up: float = math.nan) -> float:
        """One step (z up). ``a_up``: the measured vertical acceleration (m/s^2, up, gravity removed;
        the estimator's ``az_up``); without it the identifier does not run."""
        self._running = True
        if self._slewing:
            self._slew(dt)
        lam = self.lam
        e = z - zd
        de = dz - dzd
        s = de + lam * e
        paper = self.paper
        if paper:  # eq. (17) as written: no switching term, and eq. (20)'s regressor without -K S
            sat = 0.0
            w_reg = ddzd - lam * de + G
            w = w_reg - self.K * s
        else:
            x = s * self._inv_phi
            sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
            w = ddzd - lam * de - self.K * s - self.eta * sat + G
            w_reg = w
        tilt_clamped = cc < COS_TILT_MIN
        if tilt_clamped:
            cc = COS_TILT_MIN
        m_hat = self.m_hat
        u1 = (m_hat * w - self.f_hat + self.kd_hat * dzd) / cc
        u1_sat = False
        if u1 < self._u1_min:
            u1 = self._u1_min
            u1_sat = True
        elif u1 > self.thrust_max:
            u1 = self.thrust_max
            u1_sat = True
        free = (self.adapt_enabled and not u1_sat and not tilt_clamped and not self.thrust_limited)
        if self.id_en and a_up - a_up == 0.0:
            # ---- identifier: the thrust acting now is the last output through the motor lag
            if dt != self._dt_id:
                self._dt_id = dt
                self._k_lag = 1.0 - math.exp(-dt / self.motor_tau) if self.motor_tau > 0.0 else 1.0
            # (the rotor speed lags: the normalised speed n = sqrt(T / thrust_max) follows its
            # command with the motor time constant, and the thrust is thrust_max n^2)
            u_prev = self.u1
            n_cmd = math.sqrt(u_prev / self.thrust_max) if u_prev > 0.0 else 0.0
            n = self._n_act = self._n_act + (n_cmd - self._n_act) * self._k_lag
            ta = self._t_act = self.thrust_max * n * n
            if not self.adapt_enabled:
                self.in_air = False
            elif z > ID_IN_AIR_M and not self.in_air:
                self.in_air = True
                self._id_start(ta * cc)
            if free and self.in_air and a_up != self._a_last:  # (a held sample says nothing new)
                # the identifier runs on ID_PERIOD_S means: the model is linear in its regressor,
                # so it holds exactly for the means, and the filter costs a fifth at 500 Hz
                self._acc_x += ta * cc
                self._acc_y += a_up
                self._acc_v += self._dz_prev
                self._acc_n += 1
                self._acc_t += dt
                if self._acc_t >= ID_PERIOD_S - 1e-9:
                    n = self._acc_n
                    self._identify(self._acc_x / n, self._acc_y / n + G, self._acc_v / n, s, w,
                                   self._acc_t, n)
                    self._acc_x = self._acc_y = self._acc_v = self._acc_t = 0.0
                    self._acc_n = 0
                else:
                    self.dm_hat = 0.0
                self.adapting = True
            else:
                self._acc_x = self._acc_y = self._acc_v = self._acc_t = 0.0
                self._acc_n = 0
                self.dm_hat = 0.0
                self.adapting = False
                if free and not self.in_air and zd - z > SPOOL_E_M and dz < SPOOL_VZ_M_S:
                    # ground spool-up: still on the ground (below the identifier's height, not
                    # rising) with the reference above: the vehicle is heavier than m_hat. m_hat
                    # grows at SPOOL_RATE until it lifts off; the identifier then takes over.
                    # (Not the gradient law: raise-only, it would rectify the noise of S.)
                    m_new = m_hat + SPOOL_RATE * m_hat * dt
                    if m_new > self._hi:
                        m_new = self._hi
                    self.dm_hat = (m_new - m_hat) / dt
                    self.m_hat = m_new
                    self.adapting = True
            self._a_last = a_up
        elif (free and (paper or s > self.s_dz or s < -self.s_dz)):
            # adaptation (20)*, with dead-zone and projection (the paper: neither)
            dm = -self.gamma * s * w_reg
            m_new = m_hat + dm * dt
            if not paper:
                lo = self._lo
                hi = self._hi
                if m_new < lo:
                    m_new = lo
                elif m_new > hi:
                    m_new = hi
            self.dm_hat = (m_new - m_hat) / dt
            self.m_hat = m_new
            self.adapting = True
        else:
            self.dm_hat = 0.0
            self.adapting = False
        self.s = s
        self.e = e
        self.de = de
        self.w = w
        self._dz_prev = dz
        tau = self._u1_tau
        if tau > 0.0:  # output filter: the law above (and its adaptation) is unchanged
            u1 = self.u1 + (u1 - self.u1) * (dt / (dt + tau))
        self.u1 = u1
        self.u1_sat = u1_sat
        self.tilt_clamped = tilt_clamped
        return u1

    def follow(self, u1: float, z: float, dz: float, cc: float, dt: float, a_up: float = math.nan) -> float:
        """The collective is the user's (offboard attitude / rate targets with a thrust): ``u1`` (N)
        passes through, clamped to [0, thrust_max] (PX4 passes the normalised thrust to the
        allocator; no MPC_THR_MIN, no output filter). The law's surface and eq. (20)'s gradient are
        idle: with no altitude reference S means nothing, so m_hat is not adapted from it. The
        identifier keeps running (its model ``a + g = (T + F - k_d v) / m`` holds whoever sets T,
        and a pilot's thrust changes excite it), with the same gating as in :meth:`update`:
        airborne, above ID_IN_AIR_M, U1 not at a limit, the tilt compensation and the mixer not
        saturated. The output state is left at ``u1``, so the law resumes from it (z up, m)."""
        self._running = True
        if self._slewing:
            self._slew(dt)
        u1_sat = False
        tm = self.thrust_max
        if u1 < 0.0:
            u1 = 0.0
            u1_sat = True
        elif u1 > tm:
            u1 = tm
            u1_sat = True
        tilt_clamped = cc < COS_TILT_MIN
        if tilt_clamped:
            cc = COS_TILT_MIN
        free = self.adapt_enabled and not u1_sat and not tilt_clamped and not self.thrust_limited
        self.dm_hat = 0.0
        self.adapting = False
        if self.id_en and a_up - a_up == 0.0:
            if dt != self._dt_id:
                self._dt_id = dt
                self._k_lag = 1.0 - math.exp(-dt / self.motor_tau) if self.motor_tau > 0.0 else 1.0
            u_prev = self.u1
            n_cmd = math.sqrt(u_prev / tm) if u_prev > 0.0 else 0.0
            n = self._n_act = self._n_act + (n_cmd - self._n_act) * self._k_lag
            ta = self._t_act = tm * n * n
            if not self.adapt_enabled:
                self.in_air = False
            elif z > ID_IN_AIR_M and not self.in_air:
                self.in_air = True
                self._id_start(ta * cc)
            if free and self.in_air and a_up != self._a_last:
                self._acc_x += ta * cc
                self._acc_y += a_up
                self._acc_v += self._dz_prev
                self._acc_n += 1
                self._acc_t += dt
                if self._acc_t >= ID_PERIOD_S - 1e-9:
                    k = self._acc_n
                    # s = 0: the composite tracking term (eq. 20's gradient) has nothing to say
                    self._identify(self._acc_x / k, self._acc_y / k + G, self._acc_v / k, 0.0, G, self._acc_t, k)
                    self._acc_x = self._acc_y = self._acc_v = self._acc_t = 0.0
                    self._acc_n = 0
                self.adapting = True
            else:
                self._acc_x = self._acc_y = self._acc_v = self._acc_t = 0.0
                self._acc_n = 0
            self._a_last = a_up
        self.s = self.e = self.de = 0.0
        self.w = G
        self._dz_prev = dz
        self.u1 = u1
        self.u1_sat = u1_sat
        self.tilt_clamped = tilt_clamped
        return u1

    def resume(self) -> None:
        """The law takes the collective back (after :meth:`follow`): its output filter continues
        from the last collective, m_hat, F_hat and the identifier are kept."""
        self.s = self.e = self.de = 0.0
        self.w = G

    def _identify(self, thrust_v: float, f_up: float, v_up: float, s: float, w: float, dt: float,
                  n: int = 1) -> None:
        """One recursive least-squares (Kalman) step on the vertical dynamics
        ``a + g = (T + F - k_d v) / m`` (``f_up`` = a + g measured, ``thrust_v`` = T, cos(phi)
        cos(theta) x the thrust acting, ``v_up`` the vertical speed), in the coordinates
        ``beta = (1/m, (T0 + F)/m, -k_d/m)`` with the centred regressor ``(T - T0, 1, v)``, T0 a 2 s
        low-pass of T. The regressor's first component is the fc's own command, free of sensor
        noise (the accelerometer's noise is in the output only, so the estimate is unbiased);
        centring it makes a hover offset (a force, an accelerometer bias) move the intercept only,
        and 1/m moves only when the thrust varies; the linear drag is identified too because slow
        thrust variations come with vertical speed. Covariance reset to its prior when ID_REJECTS
        samples in a row fail the innovation gate (a jump of mass or force: the estimate then
        re-fits on the new data alone). At its first sample in the air the identifier is centred
        on the thrust of then, at a prior with mass and force independent (:meth:`_id_prior`);
        between jumps the parameters are random walks
        (ASMC_ID_Q_M, ASMC_ID_Q_F, ID_Q_D), the covariance capped at its prior. Then, optionally,
        the composite tracking term ``-ASMC_ID_TRACK P J^T (w, -1, 0) S`` (eq. 20's gradient)."""
        m_hat = self.m_hat
        t0 = self._t0
        b1 = 1.0 / m_hat
        c = (t0 + self.f_hat) * b1
        b2 = self._b2
        # (``dt`` s of ``n`` samples averaged: the least measurement variance scales with 1/n)
        q_m = self.id_qm * dt
        q_f = self.id_qf * dt
        q_d = ID_Q_D * dt
        k_r = dt / (ID_R_TAU_S + dt)
        r2_min = self._r2 / n
        p11 = self._p11; p12 = self._p12; p13 = self._p13  # noqa: E702
        p22 = self._p22; p23 = self._p23; p33 = self._p33  # noqa: E702
        x = thrust_v - t0
        v = v_up
        eps = b1 * x + c + b2 * v - f_up
        if -self.id_xmin < x < self.id_xmin:
            # not excited: 1/m is not informed by these samples (whatever small thrust variations the
            # noise makes here correlate with unmodelled terms), only the intercept and drag are
            x = 0.0
        q1 = p11 * x + p12 + p13 * v
        q2 = p12 * x + p22 + p23 * v
        q3 = p13 * x + p23 + p33 * v
        pp = x * q1 + q2 + v * q3
        r2 = self._r2_lp - pp  # the measurement variance, learnt from the innovations
        if r2 < r2_min:
            r2 = r2_min
        se = r2 + pp
        update = True
        e2 = eps * eps
        if e2 > self._gate2 * se:
            self._n_rej += 1
            if self._n_rej < ID_REJECTS:
                update = False
            else:  # a jump: forget everything the data said about mass and force, and centre
                # the regressor on the thrust of now (the new data start at x = 0: the first
                # samples of the new situation move the intercept, later thrust changes 1/m)
                c += b1 * x
                t0 = thrust_v
                x = 0.0
                # (uncorrelated, unlike the lift-off's prior: a jump in flight is taken as a force
                # first, and the mass learnt from the thrust variations that follow; with the
                # correlated prior the 2 N push of the disturbance scenario was learnt as more
                # than 5 % of mass: test_target_disturbance_force_is_not_learnt_as_mass failed)
                p11 = self.id_pm; p12 = 0.0; p13 = 0.0; p22 = self.id_pf; p23 = 0.0  # noqa: E702
                self._pinned = False
                q1 = 0.0
                q2 = p22
                q3 = p33 * v
                se = r2 + q2 + v * q3
                self.id_resets += 1
        if update:
            self._n_rej = 0
            self._r2_lp += (e2 - self._r2_lp) * k_r
            k1 = q1 / se
            k2 = q2 / se
            k3 = q3 / se
            b1 -= k1 * eps
            c -= k2 * eps
            b2 -= k3 * eps
            # Kalman update, then the random walks of the parameters
            p11 = p11 - k1 * q1 + q_m
            p12 = p12 - k1 * q2
            p13 = p13 - k1 * q3
            p22 = p22 - k2 * q2 + q_f
            p23 = p23 - k2 * q3
            p33 = p33 - k3 * q3 + q_d
            if p11 > self.id_pm:  # caps at the prior (no blow-up without excitation)
                f = math.sqrt(self.id_pm / p11)
                p11 = self.id_pm; p12 *= f; p13 *= f  # noqa: E702
            cap = t0 * t0 * self.id_pm + self.id_pf  # (the prior's: _id_prior)
            if p22 > cap:
                f = math.sqrt(cap / p22)
                p22 = cap; p12 *= f; p23 *= f  # noqa: E702
            if p33 > ID_P_D:
                f = math.sqrt(ID_P_D / p33)
                p33 = ID_P_D; p13 *= f; p23 *= f  # noqa: E702
            kt = self.id_track
            if kt > 0.0 and (s > self.s_dz or s < -self.s_dz) and b1 > 0.0:
                # J^T (w, -1, 0), J = d(m, F, k_d)/d(beta): dm/db1 = -m^2, dF/db1 = -(T0 + F) m, dF/dc = m
                mm = 1.0 / b1
                g1 = -mm * mm * w + c * mm * mm
                g2 = -mm
                b1 -= kt * (p11 * g1 + p12 * g2) * s * dt
                c -= kt * (p12 * g1 + p22 * g2) * s * dt
                b2 -= kt * (p13 * g1 + p23 * g2) * s * dt
        m_new = 1.0 / b1 if b1 > 1e-9 else self._hi
        if m_new < self._lo or m_new > self._hi:
            # projection for the least squares: the mass is held on its bound and taken as known
            # there (its covariance row zeroed), so the force cannot explain it away; it stays on
            # the bound (the mass-pinned failsafe watches) until the random walk or a reset frees it
            m_new = self._lo if m_new < self._lo else self._hi
            p11 = p12 = p13 = 0.0
            self._pinned = True
        elif self._pinned:  # held on the bound until a reset brings new evidence
            m_new = m_hat
            p11 = p12 = p13 = 0.0
        f_new = c * m_new - t0
        fm = self.f_max
        f_new = fm if f_new > fm else (-fm if f_new < -fm else f_new)
        b2 = ID_B2_MAX if b2 > ID_B2_MAX else (-ID_B2_MAX if b2 < -ID_B2_MAX else b2)
        # move T0 toward T: re-base the intercept and its covariance (beta' = A beta, P' = A P A^T)
        d0 = (thrust_v - t0) * (dt / (ID_T0_TAU_S + dt))
        self._t0 = t0 + d0
        p22 += 2.0 * d0 * p12 + d0 * d0 * p11
        p12 += d0 * p11
        p23 += d0 * p13
        self._p11 = p11; self._p12 = p12; self._p13 = p13  # noqa: E702
        self._p22 = p22; self._p23 = p23; self._p33 = p33  # noqa: E702
        self._b2 = b2
        self.f_hat = f_new
        self.kd_hat = -b2 * m_new
        self.dm_hat = (m_new - m_hat) / dt
        self.m_hat = m_new
        self.id_eps = eps
