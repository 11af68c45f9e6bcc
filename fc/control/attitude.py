"""Attitude sliding-mode controller (non-adaptive), roll / pitch / yaw, on FRD Euler angles.

Per axis (sign-invariant, so it runs directly on FRD angles; PAPER-NOTES: adaptive inertia
estimates would only drift in hover, so the attitude SMC is not adaptive)::

    e = angle - angle_d      (yaw: wrapped to (-pi, pi], fc.geometry.wrap_pi)
    S = de + lam e,          de = rate - rate_d
    v = angle_dd_d - lam de - K S - eta sat(S / Phi)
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
]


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
    )

    def __init__(self, vehicle, store):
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
        self.tx = self.ty = self.tz = 0.0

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
        # roll
        lam = self.lam_rp
        k = self.k_rp
        eta = self.eta_rp
        iphi = self._iphi_rp
        e = est.roll - r0
        de = p - droll
        s = de + lam * e
        x = s * iphi
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        self.tx = Ixx * (ddroll - lam * de - k * s - eta * sat) - (Iyy - Izz) * q * r - jo * q
        self.s_roll = s
        self.e_roll = e
        # pitch
        e = est.pitch - p0
        de = q - dpitch
        s = de + lam * e
        x = s * iphi
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        self.ty = Iyy * (ddpitch - lam * de - k * s - eta * sat) - (Izz - Ixx) * p * r + jo * p
        self.s_pitch = s
        self.e_pitch = e
        # yaw (wrapped error)
        lam = self.lam_y
        e = _rem(est.yaw - yaw_d, TWO_PI)  # fc.geometry.wrap_pi, inlined
        if e == _NEG_PI:
            e = PI
        de = r - yaw_rate_d
        s = de + lam * e
        x = s * self._iphi_y
        sat = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        self.tz = Izz * (yaw_acc_d - lam * de - self.k_y * s - self.eta_y * sat) - (Ixx - Iyy) * p * q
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
