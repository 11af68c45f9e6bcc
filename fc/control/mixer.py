"""Mixer: wrench (U1, tau_x, tau_y, tau_z) -> normalised motor commands, with saturation priority.

Allocation (fc.airframe, eq. (7) for 'plus'): ``c = A w^2`` with ``c = [U1, tau_x, tau_y, tau_z]``.
We work in normalised rotor *thrust* ``t_i = w_i^2 / w_max^2`` in [0, 1], in which the allocation
is linear: ``c = E t`` with ``E = A w_max^2``, and ``t = M c`` with ``M = E^-1`` computed once
(plain Gauss-Jordan, no numpy on the hot path). The motor command sent over HIL is the
normalised rotor *speed* ``u_i = w_i / w_max = sqrt(t_i)`` (SPEC: ``w_i = u_i * w_max``).

Saturation priority (PX4's sequential desaturation with airmode disabled, done in t-space)::

    1. U1 is clipped to [0, thrust_max].
    2. roll/pitch + collective: if the roll/pitch differential alone spans more than the motor
       range, roll and pitch are scaled down together (direction kept); if the top motor is
       above 1 the collective is reduced (never raised: no airmode); if the bottom motor is below
       0 roll/pitch are scaled down so that it sits at 0.
    3. yaw gets what is left: scaled by the largest k in [0, 1] that keeps every motor in range.

So a huge yaw demand is cut before roll, pitch or thrust are touched. ``mix`` returns True when
anything was cut. A NaN/Inf anywhere in the wrench gives all motors 0 and True: NaN never reaches
the motors (the caller decides the failsafe; 0 is right on the ground).
"""
from __future__ import annotations

import math

from fc.airframe import ConfigError, Vehicle, allocation_matrix
from fc.messages import Wrench

_sqrt = math.sqrt


def invert4(a: list[list[float]]) -> list[list[float]]:
    """Inverse of a 4x4 matrix (Gauss-Jordan with partial pivoting). Raises on singular input."""
    n = 4
    m = [list(map(float, row)) + [1.0 if i == j else 0.0 for j in range(n)] for i, row in enumerate(a)]
    for col in range(n):
        piv = max(range(col, n), key=lambda r: abs(m[r][col]))
        if abs(m[piv][col]) < 1e-300:
            raise ConfigError("allocation matrix is singular: this rotor geometry cannot be mixed")
        m[col], m[piv] = m[piv], m[col]
        p = m[col][col]
        m[col] = [x / p for x in m[col]]
        for r in range(n):
            if r != col:
                f = m[r][col]
                if f != 0.0:
                    m[r] = [x - f * y for x, y in zip(m[r], m[col])]
    return [row[n:] for row in m]


class Mixer:
    """``mix(wrench, u_out) -> bool``: fills ``u_out[0..3]`` with motor commands in [0, 1].

    After a call: ``w`` (rotor speeds, rad/s, list reused), ``omega_bar`` (sum s_i w_i, eq. (8)),
    ``achieved`` (the wrench the commanded speeds really produce, a reused Wrench), and the flags
    ``saturated``, ``thrust_cut`` (collective differs from the demand), ``rp_cut``, ``yaw_cut``,
    ``nonfinite``.
    """

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        A = allocation_matrix(vehicle)
        w2 = vehicle.w_max * vehicle.w_max
        E = [[a * w2 for a in row] for row in A]  # c = E t
        M = invert4(E)  # t = M c ; M[i][j]: motor i, wrench component j
        self._E = E
        self._M = M
        col0 = [M[i][0] for i in range(4)]
        if max(col0) - min(col0) > 1e-9 * max(abs(x) for x in col0):
            raise ConfigError("mixer: collective thrust must load every rotor equally (symmetric geometry)")
        self._kT = col0[0]  # t per newton of collective
        self._mx = tuple(M[i][1] for i in range(4))
        self._my = tuple(M[i][2] for i in range(4))
        self._mz = tuple(M[i][3] for i in range(4))
        self._spin = tuple(float(r.spin) for r in vehicle.rotors)
        self.w_max = vehicle.w_max
        self.thrust_max = vehicle.thrust_max
        self.w = [0.0, 0.0, 0.0, 0.0]
        self.omega_bar = 0.0
        self.achieved = Wrench()
        self.saturated = False
        self.thrust_cut = False
        self.rp_cut = False
        self.yaw_cut = False
        self.nonfinite = False

    # ---------------------------------------------------------------------------------------
    def torque_scale_px4(self) -> tuple[float, float, float]:
        """N m that a PX4 *normalised* torque of 1 means on this vehicle, per axis (roll, pitch, yaw).

        PX4's control allocator normalises the columns of the pseudo-inverse mix matrix:
        ``s = sqrt(sum_i M_ij^2 / (n_nonzero / 2))`` (roll and pitch share the larger scale), and a
        normalised command of 1 then produces ``1 / s`` N m. Quad '+': sqrt(2) l b w_max^2 for
        roll/pitch; quad-X: 2 l b w_max^2; yaw 2 sqrt(2) d w_max^2 for both.
        """

        def scale(col):
            nz = [x for x in col if abs(x) > 1e-12 * max(abs(y) for y in col)]
            return _sqrt(sum(x * x for x in col) / (len(nz) / 2.0))

        srp = max(scale(self._mx), scale(self._my))
        return 1.0 / srp, 1.0 / srp, 1.0 / scale(self._mz)

    def forward(self, t: list[float]) -> tuple[float, float, float, float]:
        """Wrench produced by normalised rotor thrusts t (= (w/w_max)^2). For tests and logs."""
        E = self._E
        return tuple(sum(E[r][i] * t[i] for i in range(4)) for r in range(4))  # type: ignore[return-value]

    # ---------------------------------------------------------------------------------------
    def mix(self, wr: Wrench, u_out: list) -> bool:
        T = wr.thrust
        tx = wr.tx
        ty = wr.ty
        tz = wr.tz
        chk = T + tx + ty + tz
        if chk - chk != 0.0:  # NaN or Inf somewhere
            u_out[0] = u_out[1] = u_out[2] = u_out[3] = 0.0
            w = self.w
            w[0] = w[1] = w[2] = w[3] = 0.0
            self.omega_bar = 0.0
            a = self.achieved
            a.thrust = a.tx = a.ty = a.tz = 0.0
            self.saturated = self.thrust_cut = self.rp_cut = self.yaw_cut = True
            self.nonfinite = True
            return True
        self.nonfinite = False
        thrust_cut = rp_cut = yaw_cut = False
        if T < 0.0:
            T = 0.0
            thrust_cut = True
        elif T > self.thrust_max:
            T = self.thrust_max
            thrust_cut = True
        c = self._kT * T
        mx = self._mx
        my = self._my
        r0 = mx[0] * tx + my[0] * ty
        r1 = mx[1] * tx + my[1] * ty
        r2 = mx[2] * tx + my[2] * ty
        r3 = mx[3] * tx + my[3] * ty
        # (explicit comparisons: builtins max/min of 4 floats cost 5x more)
        rmax = r0 if r0 > r1 else r1
        if r2 > rmax:
            rmax = r2
        if r3 > rmax:
            rmax = r3
        rmin = r0 if r0 < r1 else r1
        if r2 < rmin:
            rmin = r2
        if r3 < rmin:
            rmin = r3
        k = 1.0
        rng = rmax - rmin
        if rng > 1.0:  # roll/pitch alone exceed the motor range: scale them, keep the direction
            k = 1.0 / rng
            rp_cut = True
        if c + k * rmax > 1.0:  # top motor above range: reduce collective (never raise it)
            c = 1.0 - k * rmax
            thrust_cut = True
        elif c + k * rmin < 0.0:  # bottom motor below 0 at this collective: scale roll/pitch
            k = c / -rmin if rmin < 0.0 else 0.0
            rp_cut = True
        t0 = c + k * r0
        t1 = c + k * r1
        t2 = c + k * r2
        t3 = c + k * r3
        # yaw: whatever room is left
        mz = self._mz
        y0 = mz[0] * tz
        y1 = mz[1] * tz
        y2 = mz[2] * tz
        y3 = mz[3] * tz
        ky = 1.0
        # unrolled (no tuples on the hot path): the largest ky keeping t_i + ky y_i in [0, 1]
        if y0 > 0.0:
            if t0 + y0 > 1.0:
                kk = (1.0 - t0) / y0
                if kk < ky:
                    ky = kk
        elif y0 < 0.0 and t0 + y0 < 0.0:
            kk = t0 / -y0
            if kk < ky:
                ky = kk
        if y1 > 0.0:
            if t1 + y1 > 1.0:
                kk = (1.0 - t1) / y1
                if kk < ky:
                    ky = kk
        elif y1 < 0.0 and t1 + y1 < 0.0:
            kk = t1 / -y1
            if kk < ky:
                ky = kk
        if y2 > 0.0:
            if t2 + y2 > 1.0:
                kk = (1.0 - t2) / y2
                if kk < ky:
                    ky = kk
        elif y2 < 0.0 and t2 + y2 < 0.0:
            kk = t2 / -y2
            if kk < ky:
                ky = kk
        if y3 > 0.0:
            if t3 + y3 > 1.0:
                kk = (1.0 - t3) / y3
                if kk < ky:
                    ky = kk
        elif y3 < 0.0 and t3 + y3 < 0.0:
            kk = t3 / -y3
            if kk < ky:
                ky = kk
        if ky < 1.0:
            yaw_cut = True
            if ky < 0.0:
                ky = 0.0
        t0 += ky * y0
        t1 += ky * y1
        t2 += ky * y2
        t3 += ky * y3
        # rounding guard
        t0 = 0.0 if t0 < 0.0 else (1.0 if t0 > 1.0 else t0)
        t1 = 0.0 if t1 < 0.0 else (1.0 if t1 > 1.0 else t1)
        t2 = 0.0 if t2 < 0.0 else (1.0 if t2 > 1.0 else t2)
        t3 = 0.0 if t3 < 0.0 else (1.0 if t3 > 1.0 else t3)
        u0 = _sqrt(t0)
        u1 = _sqrt(t1)
        u2 = _sqrt(t2)
        u3 = _sqrt(t3)
        u_out[0] = u0
        u_out[1] = u1
        u_out[2] = u2
        u_out[3] = u3
        wm = self.w_max
        w = self.w
        w[0] = u0 * wm
        w[1] = u1 * wm
        w[2] = u2 * wm
        w[3] = u3 * wm
        s = self._spin
        self.omega_bar = (s[0] * u0 + s[1] * u1 + s[2] * u2 + s[3] * u3) * wm
        a = self.achieved
        sat = thrust_cut or rp_cut or yaw_cut
        if sat:
            E = self._E
            a.thrust = E[0][0] * t0 + E[0][1] * t1 + E[0][2] * t2 + E[0][3] * t3
            a.tx = E[1][0] * t0 + E[1][1] * t1 + E[1][2] * t2 + E[1][3] * t3
            a.ty = E[2][0] * t0 + E[2][1] * t1 + E[2][2] * t2 + E[2][3] * t3
            a.tz = E[3][0] * t0 + E[3][1] * t1 + E[3][2] * t2 + E[3][3] * t3
        else:
            a.thrust = T
            a.tx = tx
            a.ty = ty
            a.tz = tz
        self.saturated = sat
        self.thrust_cut = thrust_cut
        self.rp_cut = rp_cut
        self.yaw_cut = yaw_cut
        return sat
