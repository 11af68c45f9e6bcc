"""Attitude sliding-mode controller (non-adaptive), roll / pitch / yaw, on FRD Euler angles.

Per axis (sign-invariant, so it runs directly on FRD angles; PAPER-NOTES: adaptive inertia
estimates would only drift in hover, so the attitude SMC is not adaptive)::

    e = angle - angle_d      (yaw: wrapped to (-pi, pi], fc.geometry.wrap_pi)
    S = de + lam e,          de = rate - rate_d
    v = angle_dd_d - lam de - ki e - K S - eta sat(S / Phi)     (S = de + lam e + ki int(e))
    tau_x = Ixx v - (Iyy - Izz) q r - Jr Omega_bar q
    tau_y = Iyy v - (Izz - Ixx) p r + Jr Omega_bar p
    tau_z = Izz v - (Ixx - Iyy) p q

The coupling terms cancel those of eq. (4)-(6) as the plant writes them in FRD body rates
(``I dw = tau - w x (I w) - w x h``, ``h = [0, 0, -Jr Omega_bar]``, Omega_bar = sum s_i w_i of the
*commanded* rotor speeds of the previous step, given by the caller; SMC_GYRO_FF = 0 drops the
gyroscopic part). As in the paper, the body rates p, q, r stand for the Euler rates (exact at
hover; the error is second order in the tilt).

Roll and pitch set-points come from the position loop as raw commands; they pass through a
critically damped filter ``wn^2 / (s + wn)^2`` (SMC_RP_WN, integrated semi-implicitly, wn dt
capped at 0.5) that gives the SMC smooth and mutually consistent ``angle_d, dangle_d, ddangle_d``. Yaw set-points come straight from the reference generator
(already smooth, with rate and acceleration).
"""
from __future__ import annotations

import math

from fc.geometry import PI, TWO_PI
from fc.params import ParamDef

from ._tunable import Tunable

_rem = math.remainder
_NEG_PI = -PI
_sqrt = math.sqrt
TINY = 1e-30  # decaying filter states below this are set to 0 (no subnormal floats)

PARAMS = [
    ParamDef("SMC_RP_LAM", 6.0, 0.5, 50.0, "1/s", "roll/pitch sliding surface slope lambda"),
    ParamDef("SMC_RP_K", 12.0, 0.5, 100.0, "1/s", "roll/pitch reaching gain K"),
    ParamDef("SMC_RP_ETA", 2.0, 0.0, 50.0, "rad/s^2", "roll/pitch switching gain eta"),
    ParamDef("SMC_RP_PHI", 0.5, 0.01, 10.0, "rad/s", "roll/pitch boundary-layer width Phi"),
    ParamDef("SMC_Y_LAM", 2.0, 0.1, 20.0, "1/s", "yaw sliding surface slope lambda"),
    ParamDef("SMC_Y_K", 4.0, 0.1, 50.0, "1/s", "yaw reaching gain K"),
    ParamDef("SMC_Y_ETA", 0.5, 0.0, 20.0, "rad/s^2", "yaw switching gain eta"),
    ParamDef("SMC_Y_PHI", 0.5, 0.01, 10.0, "rad/s", "yaw boundary-layer width Phi"),
    ParamDef("SMC_RP_WN", 15.0, 1.0, 100.0, "rad/s", "natural frequency of the roll/pitch set-point filter"),
    ParamDef("SMC_GYRO_FF", 1.0, 0.0, 1.0, "", "1: cancel the rotor gyroscopic torque Jr Omega_bar of eq. (4)-(5)"),
    ParamDef("SMC_RP_I", 9.0, 0.0, 400.0, "1/s^2",
             "roll/pitch integral sliding surface: S = de + lam e + SMC_RP_I int(e) (0 = the paper's surface)"),
    ParamDef("SMC_Y_I", 1.0, 0.0, 100.0, "1/s^2", "yaw integral sliding surface gain (0 = the paper's surface)"),
    ParamDef("SMC_RP_I_LIM", 40.0, 0.0, 500.0, "rad/s^2",
             "roll/pitch: the largest disturbance acceleration (torque / inertia) the integral may hold (anti-windup)"),
    ParamDef("SMC_Y_I_LIM", 3.0, 0.0, 100.0, "rad/s^2", "yaw: the largest disturbance acceleration the integral may hold"),
    ParamDef("SMC_DO_RP_L", 300.0, 0.0, 5000.0, "rad/s^3",
             "roll/pitch super-twisting disturbance observer on the gyro rate: bound L of the disturbance's rate of change "
             "(alpha = 1.5 sqrt(L), beta = 1.1 L; 0 = off, the paper)"),
    ParamDef("SMC_DO_Y_L", 20.0, 0.0, 5000.0, "rad/s^3", "yaw super-twisting disturbance observer: L (0 = off)"),
]


def _s_hold(d: float, k: float, eta: float, phi: float) -> float:
    """The surface value at which the reaching law K S + eta sat(S / Phi) balances a disturbance
    acceleration d >= 0 (rad/s^2): the integral's anti-windup bound is this over its gain."""
    kk = k + eta / phi
    s = d / kk if kk > 0.0 else 0.0
    if s > phi and k > 0.0:
        s = (d - eta) / k
    return s if s > 0.0 else 0.0


class AttitudeSmc(Tunable):
    """``update(est, roll_c, pitch_c, yaw_d, yaw_rate_d, yaw_acc_d, omega_bar, dt)`` -> (tx, ty, tz)
    in the attributes ``tx, ty, tz``. Logs: ``s_roll, s_pitch, s_yaw, e_roll, e_pitch, e_yaw``,
    ``roll_d, pitch_d, yaw_d`` (filtered set-points) and their rates/accelerations."""

    _BIND = (
        ("SMC_RP_LAM", "lam_rp", 1.0, True),
        ("SMC_RP_K", "k_rp", 1.0, True),
        ("SMC_RP_ETA", "eta_rp", 1.0, True),
        ("SMC_RP_PHI", "phi_rp", 1.0, True),
        ("SMC_Y_LAM", "lam_y", 1.0, True),
        ("SMC_Y_K", "k_y", 1.0, True),
        ("SMC_Y_ETA", "eta_y", 1.0, True),
        ("SMC_Y_PHI", "phi_y", 1.0, True),
        ("SMC_RP_WN", "wn", 1.0, True),
        ("SMC_GYRO_FF", "gyro_ff", 1.0, True),
        ("SMC_RP_I", "ki_rp", 1.0, True),
        ("SMC_Y_I", "ki_y", 1.0, True),
        ("SMC_RP_I_LIM", "ilim_rp", 1.0, False),
        ("SMC_Y_I_LIM", "ilim_y", 1.0, False),
        ("SMC_DO_RP_L", "do_l_rp", 1.0, False),
        ("SMC_DO_Y_L", "do_l_y", 1.0, False),
        ("ASMC_PAPER", "paper_p", 1.0, False),
    )

    def __init__(self, vehicle, store):
        self.motor_tau = vehicle.motor_tau
        self.Ixx = vehicle.Ixx
        self.Iyy = vehicle.Iyy
        self.Izz = vehicle.Izz
        self.Jr = vehicle.Jr
        self._dt = -1.0
        self._bind_params(store)
        self.reset()

    def _derive(self) -> None:
        self._iphi_rp = 1.0 / self.phi_rp
        self._iphi_y = 1.0 / self.phi_y
        self._dt = -1.0
        # the paper's attitude law ("same steps" as altitude): no switching term, no integral
        self.paper = self.paper_p >= 0.5
        p = self.paper
        self._eta_rp = 0.0 if p else self.eta_rp
        self._eta_y = 0.0 if p else self.eta_y
        self._ki_rp = 0.0 if p else self.ki_rp
        self._ki_y = 0.0 if p else self.ki_y
        # anti-windup: |ki sigma| at most the surface that holds SMC_*_I_LIM
        self._smax_rp = _s_hold(self.ilim_rp, self.k_rp, self._eta_rp, self.phi_rp)
        self._smax_y = _s_hold(self.ilim_y, self.k_y, self._eta_y, self.phi_y)
        lrp = 0.0 if p else self.do_l_rp
        ly = 0.0 if p else self.do_l_y
        self._do_a_rp, self._do_b_rp = 1.5 * math.sqrt(lrp), 1.1 * lrp
        self._do_a_y, self._do_b_y = 1.5 * math.sqrt(ly), 1.1 * ly

    def reset(self, roll: float = 0.0, pitch: float = 0.0) -> None:
        self._snap_gains()
        self._running = False
        self._r = roll
        self._p = pitch
        self._dr = self._dp = 0.0
        self.roll_d = roll
        self.pitch_d = pitch
        self.yaw_d = 0.0
        self.droll_d = self.dpitch_d = self.dyaw_d = 0.0
        self.ddroll_d = self.ddpitch_d = self.ddyaw_d = 0.0
        self.s_roll = self.s_pitch = self.s_yaw = 0.0
        self.e_roll = self.e_pitch = self.e_yaw = 0.0
        self.i_roll = self.i_pitch = self.i_yaw = 0.0  # integrals of the errors, rad s
        # super-twisting disturbance observers on the body rates: rate estimates and disturbance
        # accelerations (rad/s^2) d_*; the torques the rotors deliver now (the last command through
        # the motor lag)
        self._wp = self._wq = self._wr = None
        self._p_last = self._q_last = self._r_last = math.nan
        self._dt_do = -1.0
        self._k_do = 0.0
        self.d_roll = self.d_pitch = self.d_yaw = 0.0
        self._txf = self._tyf = self._tzf = 0.0
        self.tx = self.ty = self.tz = 0.0
        self.freeze_i = False  # set by the caller while the mixer cuts roll/pitch/yaw (anti-windup)

    def update(self, est, roll_c: float, pitch_c: float, yaw_d: float, yaw_rate_d: float,
               yaw_acc_d: float, omega_bar: float, dt: float) -> None:
        self._running = True
        if self._slewing:
            self._slew(dt)
        # set-point filter: critically damped wn^2/(s+wn)^2, semi-implicit (as the reference
        # generator): the rate is the exact discrete derivative of the angle, the acceleration
        # that of the rate
        if dt != self._dt:
            self._dt = dt
            self._k = min(self.wn, 0.5 / dt)
        k = self._k
        kk = k * k
        k2 = 2.0 * k
        droll = self._dr
        ddroll = kk * (roll_c - self._r) - k2 * droll
        droll += ddroll * dt
        r0 = self._r + droll * dt
        dpitch = self._dp
        ddpitch = kk * (pitch_c - self._p) - k2 * dpitch
        dpitch += ddpitch * dt
        p0 = self._p + dpitch * dt
        # flush decaying states to zero before they turn subnormal (x86 subnormals are ~100x slower)
        self._r = r0 if (r0 > TINY or r0 < -TINY) else 0.0
        self._dr = droll if (droll > TINY or droll < -TINY) else 0.0
        self._p = p0 if (p0 > TINY or p0 < -TINY) else 0.0
        self._dp = dpitch if (dpitch > TINY or dpitch < -TINY) else 0.0

        p = est.p
        q = est.q
        r = est.r
        Ixx = self.Ixx
        Iyy = self.Iyy
        Izz = self.Izz
        jo = self.gyro_ff * self.Jr * omega_bar
        if self._do_b_rp > 0.0 or self._do_b_y > 0.0:
            self._observe(p, q, r, Ixx, Iyy, Izz, self.Jr * omega_bar, dt)
        # roll; integral sliding surface S = de + lam e + ki int(e), v = dd_d - lam de - ki e - K S - eta sat
        lam = self.lam_rp
        k = self.k_rp
        eta = self._eta_rp
        iphi = self._iphi_rp
        ki = self._ki_rp
        frz = self.freeze_i
        e = est.roll - r0
        de = p - droll
        if ki > 0.0:
            ig = self.i_roll
            if not frz:
                ig += e * dt
                lim = self._smax_rp / ki
                ig = lim if ig > lim else (-lim if ig < -lim else ig)
                self.i_roll = ig
            s = de + lam * e + ki * ig
        else:
            s = de + lam * e
        x = s * iphi
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        self.tx = (Ixx * (ddroll - lam * de - ki * e - k * s - eta * sat - self.d_roll)
                   - (Iyy - Izz) * q * r - jo * q)
        self.s_roll = s
        self.e_roll = e
        # pitch
        e = est.pitch - p0
        de = q - dpitch
        if ki > 0.0:
            ig = self.i_pitch
            if not frz:
                ig += e * dt
                lim = self._smax_rp / ki
                ig = lim if ig > lim else (-lim if ig < -lim else ig)
                self.i_pitch = ig
            s = de + lam * e + ki * ig
        else:
            s = de + lam * e
        x = s * iphi
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        self.ty = (Iyy * (ddpitch - lam * de - ki * e - k * s - eta * sat - self.d_pitch)
                   - (Izz - Ixx) * p * r + jo * p)
        self.s_pitch = s
        self.e_pitch = e
        # yaw (wrapped error)
        lam = self.lam_y
        ki = self._ki_y
        e = _rem(est.yaw - yaw_d, TWO_PI)  # fc.geometry.wrap_pi, inlined
        if e == _NEG_PI:
            e = PI
        de = r - yaw_rate_d
        if ki > 0.0:
            ig = self.i_yaw
            if not frz:
                ig += e * dt
                lim = self._smax_y / ki
                ig = lim if ig > lim else (-lim if ig < -lim else ig)
                self.i_yaw = ig
            s = de + lam * e + ki * ig
        else:
            s = de + lam * e
        x = s * self._iphi_y
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        self.tz = (Izz * (yaw_acc_d - lam * de - ki * e - self.k_y * s - self._eta_y * sat - self.d_yaw)
                   - (Ixx - Iyy) * p * q)
        self.s_yaw = s
        self.e_yaw = e
        self.roll_d = r0
        self.pitch_d = p0
        self.yaw_d = yaw_d
        self.droll_d = droll
        self.dpitch_d = dpitch
        self.dyaw_d = yaw_rate_d
        self.ddroll_d = ddroll
        self.ddpitch_d = ddpitch
        self.ddyaw_d = yaw_acc_d

    def _observe(self, p: float, q: float, r: float, Ixx: float, Iyy: float, Izz: float, jo: float,
                 dt: float) -> None:
        """Super-twisting disturbance observers (the paper's eq. 21-22 on the body rates): for each
        axis ``w' = f + d`` with ``f`` the modelled angular acceleration (the torque the rotors
        deliver now, i.e. the last command through the motor lag, plus eq. (4)-(6)'s coupling and
        gyroscopic terms), ``e = w_meas - w_hat``, ``w_hat' = f + d_hat + alpha |e|^(1/2) sgn e``,
        ``d_hat' = beta sgn e``: d_hat converges in finite time to any disturbance whose rate stays
        below L (Levant gains alpha = 1.5 sqrt(L), beta = 1.1 L) and is bounded by SMC_*_I_LIM."""
        if p == self._p_last and q == self._q_last and r == self._r_last:
            # a repeated gyro sample (the estimator holds the last good one over bad samples) says
            # nothing new: integrating the model against it would wind the disturbance up
            self._wp = p
            self._wq = q
            self._wr = r
            return
        self._p_last = p
        self._q_last = q
        self._r_last = r
        if dt != self._dt_do:
            self._dt_do = dt
            self._k_do = dt / (self.motor_tau + dt)
        k = self._k_do
        txf = self._txf = self._txf + (self.tx - self._txf) * k
        tyf = self._tyf = self._tyf + (self.ty - self._tyf) * k
        wp = self._wp
        if wp is None:
            wp = self._wp = p
            self._wq = q
            self._wr = r
        b = self._do_b_rp
        if b > 0.0:
            a = self._do_a_rp
            lim = self.ilim_rp
            bdt = b * dt
            e = p - wp
            d = self.d_roll
            if e > 0.0:
                self._wp = wp + ((txf + (Iyy - Izz) * q * r + jo * q) / Ixx + d + a * _sqrt(e)) * dt
                d += bdt
            elif e < 0.0:
                self._wp = wp + ((txf + (Iyy - Izz) * q * r + jo * q) / Ixx + d - a * _sqrt(-e)) * dt
                d -= bdt
            else:
                self._wp = wp + ((txf + (Iyy - Izz) * q * r + jo * q) / Ixx + d) * dt
            self.d_roll = lim if d > lim else (-lim if d < -lim else d)
            wq = self._wq
            e = q - wq
            d = self.d_pitch
            f = (tyf + (Izz - Ixx) * p * r - jo * p) / Iyy + d
            if e > 0.0:
                self._wq = wq + (f + a * _sqrt(e)) * dt
                d += bdt
            elif e < 0.0:
                self._wq = wq + (f - a * _sqrt(-e)) * dt
                d -= bdt
            else:
                self._wq = wq + f * dt
            self.d_pitch = lim if d > lim else (-lim if d < -lim else d)
        b = self._do_b_y
        if b > 0.0:
            tzf = self._tzf = self._tzf + (self.tz - self._tzf) * k
            a = self._do_a_y
            lim = self.ilim_y
            wr = self._wr
            e = r - wr
            d = self.d_yaw
            f = (tzf + (Ixx - Iyy) * p * q) / Izz + d
            if e > 0.0:
                self._wr = wr + (f + a * _sqrt(e)) * dt
                d += b * dt
            elif e < 0.0:
                self._wr = wr + (f - a * _sqrt(-e)) * dt
                d -= b * dt
            else:
                self._wr = wr + f * dt
            self.d_yaw = lim if d > lim else (-lim if d < -lim else d)
