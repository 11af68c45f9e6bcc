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
    reaction would be learnt as mass.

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
]


def ned_to_up(z_ned: float, vz_ned: float, az_ned: float) -> tuple[float, float, float]:
    """The frame conversion of the altitude law: NED down -> the paper's z up."""
    return -z_ned, -vz_ned, -az_ned


class AltitudeAsmc(Tunable):
    """Altitude ASMC. ``update(z, dz, z_d, dz_d, ddz_d, cc, dt) -> U1`` with z-up arguments.

    Attributes for logs: ``s`` (S_z), ``e`` (e_z), ``w`` (regressor), ``u1``, ``m_hat``,
    ``dm_hat`` (kg/s), ``adapting`` (bool), ``u1_sat``, ``tilt_clamped``.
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
    )

    def __init__(self, thrust_max: float, store):
        self.thrust_max = thrust_max
        self.m_hat = 0.0  # (set from ASMC_M0 below, once the bounds are bound)
        self._bind_params(store)
        self.m_hat = self._project(self.m0)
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
        self._u1_tau = 1.0 / (6.283185307179586 * self.u1_lpf_hz) if self.u1_lpf_hz > 0.0 else 0.0
        self.m_hat = self._project(self.m_hat)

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
        elif not keep_mass:
            self.m_hat = self._project(self.m0)
        self.s = self.e = self.de = 0.0
        self.w = G
        self.dm_hat = 0.0
        self.adapting = False
        self.u1 = self.m_hat * G / max(cc, COS_TILT_MIN)

    def update(self, z: float, dz: float, zd: float, dzd: float, ddzd: float, cc: float, dt: float) -> float:
        self._running = True
        if self._slewing:
            self._slew(dt)
        lam = self.lam
        e = z - zd
        de = dz - dzd
        s = de + lam * e
        x = s * self._inv_phi
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        w = ddzd - lam * de - self.K * s - self.eta * sat + G
        tilt_clamped = cc < COS_TILT_MIN
        if tilt_clamped:
            cc = COS_TILT_MIN
        m_hat = self.m_hat
        u1 = m_hat * w / cc
        u1_sat = False
        if u1 < self._u1_min:
            u1 = self._u1_min
            u1_sat = True
        elif u1 > self.thrust_max:
            u1 = self.thrust_max
            u1_sat = True
        # adaptation (20)*, with dead-zone, anti-windup and projection
        if (self.adapt_enabled and not u1_sat and not tilt_clamped and not self.thrust_limited
                and (s > self.s_dz or s < -self.s_dz)):
            dm = -self.gamma * s * w
            m_new = m_hat + dm * dt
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
        tau = self._u1_tau
        if tau > 0.0:  # output filter: the law above (and its adaptation) is unchanged
            u1 = self.u1 + (u1 - self.u1) * (dt / (dt + tau))
        self.u1 = u1
        self.u1_sat = u1_sat
        self.tilt_clamped = tilt_clamped
        return u1
