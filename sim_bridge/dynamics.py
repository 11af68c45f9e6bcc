"""Rigid-body quadrotor plant: the paper's eq. (1)-(8) in NED / FRD, RK4 in plain Python floats.

Frames (SPEC): world NED (x north, y east, z down, origin = home at ground level), body FRD.
The attitude is the unit quaternion (qw, qx, qy, qz) rotating body vectors into NED.

State (17 floats, order of :data:`STATE_NAMES`)::

    x, y, z          position NED, m
    vx, vy, vz       velocity NED, m/s
    qw, qx, qy, qz   attitude quaternion body -> NED
    p, q, r          body rates FRD, rad/s
    w1 .. w4         actual rotor speeds, rad/s (>= 0)

Model (free flight, :func:`derivative`)::

    T_i   = e_i b w_i^2                       rotor thrust along -z body (e_i = motor efficiency, 1)
    m dv  = R [0, 0, -sum T_i] + m [0, 0, g] + F_ext + k_drag (v_wind - v)      eq. (1)-(3), NED
    dq    = 1/2 q (x) [0, p, q, r]            exact quaternion kinematics (renormalised each step)
    I dw  = tau - w x (I w) - w x h,  h = [0, 0, -Jr Omega_bar],  Omega_bar = sum s_i w_i   eq. (4)-(6), (8)
    tau   = [sum -y_i T_i, sum x_i T_i, sum s_i e_i d w_i^2]   (geometry of fc.airframe, eq. (7))
    dw_i  = (w_cmd_i - w_i) / motor_tau       first-order motor lag, w_cmd_i clamped to [0, w_max]

A CCW rotor (s_i = +1) has its angular momentum pointing up, i.e. along -z FRD, hence the sign of
h. Written in FLU this is exactly the paper's ``- Jr Omega_bar theta_dot`` term of eq. (4); in pitch it
gives ``+ Jr Omega_bar phi_dot`` where eq. (5) prints ``-`` (a cross product cannot give both; we
follow the physics: total angular momentum is conserved, see docs/SIMULATOR.md). The paper's
rotation equations use Euler rates; here they act on body rates (identical at hover) and the
kinematics are exact. Like the paper, the reaction torque of accelerating rotors (Jr dOmega/dt) is left out.

Additions to the paper, all zero/neutral by default except the drag: external force ``ext_force_ned``
(N), wind ``wind_ned`` (m/s) acting through the linear air drag ``drag_coeff`` N/(m/s) on the
air-relative velocity (default :data:`DEFAULT_DRAG` = 0.05; set 0 for the paper's model exactly --
in hover, with no wind, the drag is zero anyway), per-motor efficiency factors, ground contact.

Integration: classic RK4 on the 13 rigid-body states. The motor lag is linear and decoupled, so it
is solved exactly over the step (w at t, t + h/2, t + h from the exponential); the RK4 stages use
those values, which keeps RK4's 4th order and lets stages 2 and 3 share one rotor-force evaluation.

Ground contact (z = 0 is the ground): see :meth:`Plant.step`.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from fc.airframe import Vehicle
from fc.geometry import G, euler_from_quat, quat_from_euler

STATE_NAMES: tuple[str, ...] = (
    "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r", "w1", "w2", "w3", "w4",
)
DEFAULT_DRAG = 0.05  # N/(m/s), linear drag on the air-relative velocity (not in the paper)
GROUND_LEVEL_TAU_S = 0.05  # s, time constant of the roll/pitch decay while resting on the ground


class Plant:
    """The true vehicle. Plain float attributes (NED / FRD, SI); ``step`` is the hot path."""

    def __init__(self, vehicle: Vehicle, cg: Sequence[float] = (0.0, 0.0, 0.0)):
        self.vehicle = vehicle
        # centre of gravity in body FRD relative to the rotors' centre (m): the thrust arms become
        # r_i - cg (a scenario's [vehicle] cg; the fc is not told). Vertical thrust makes cg_z irrelevant.
        self.cg = (float(cg[0]), float(cg[1]), float(cg[2]))
        self.mass: float = vehicle.mass  # kg, true total mass; may be changed at run time
        self.drag_coeff: float = DEFAULT_DRAG  # N/(m/s)
        self.ext_force_ned: list[float] = [0.0, 0.0, 0.0]  # N, external force, NED
        self.wind_ned: list[float] = [0.0, 0.0, 0.0]  # m/s, wind velocity, NED
        self.x = self.y = self.z = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.qw, self.qx, self.qy, self.qz = 1.0, 0.0, 0.0, 0.0
        self.p = self.q = self.r = 0.0
        self.w: list[float] = [0.0, 0.0, 0.0, 0.0]  # actual rotor speeds, rad/s
        self.on_ground: bool = True  # resting on z = 0 (the vehicle starts on the ground)
        self.accel_ned: list[float] = [0.0, 0.0, 0.0]  # last total acceleration incl. contact, m/s^2
        self._Ixx, self._Iyy, self._Izz = vehicle.Ixx, vehicle.Iyy, vehicle.Izz
        self._Jr = vehicle.Jr
        Ixx, Iyy, Izz = vehicle.Ixx, vehicle.Iyy, vehicle.Izz
        self._iIxx, self._iIyy, self._iIzz = 1.0 / Ixx, 1.0 / Iyy, 1.0 / Izz
        self._cyz, self._czx, self._cxy = Iyy - Izz, Izz - Ixx, Ixx - Iyy  # Euler's-equation couplings
        self._w_max = vehicle.w_max
        self._tau = vehicle.motor_tau
        self._spin = tuple(float(r.spin) for r in vehicle.rotors)
        self.motor_efficiency: list[float] = [1.0, 1.0, 1.0, 1.0]
        self._update_coeffs()
        self._lag_dt = -1.0  # dt the cached motor-lag factors belong to
        self._lag_half = self._lag_full = 0.0

    # -- configuration ------------------------------------------------------------------------
    def set_motor_efficiency(self, eff: Sequence[float]) -> None:
        """Per-motor thrust and drag-torque factors, 0..1 (1 = healthy, 0 = dead motor)."""
        if len(eff) != 4:
            raise ValueError("motor efficiency needs 4 factors")
        self.motor_efficiency = [min(1.0, max(0.0, float(e))) for e in eff]
        self._update_coeffs()

    def _update_coeffs(self) -> None:
        v, e = self.vehicle, self.motor_efficiency
        rs = v.rotors
        self._kT = tuple(v.b * e[i] for i in range(4))  # thrust N/(rad/s)^2
        cx, cy = self.cg[0], self.cg[1]
        self._kx = tuple(-(rs[i].y - cy) * v.b * e[i] for i in range(4))  # roll torque
        self._ky = tuple((rs[i].x - cx) * v.b * e[i] for i in range(4))  # pitch torque
        self._kz = tuple(rs[i].spin * v.d * e[i] for i in range(4))  # yaw torque

    # -- state access ---------------------------------------------------------------------------
    def get_state(self) -> list[float]:
        """The 17-float state vector in :data:`STATE_NAMES` order."""
        return [self.x, self.y, self.z, self.vx, self.vy, self.vz, self.qw, self.qx, self.qy, self.qz,
                self.p, self.q, self.r, *self.w]

    def set_state(self, s: Sequence[float]) -> None:
        """Set the whole state (quaternion renormalised); ``on_ground`` follows from z < 0."""
        (self.x, self.y, self.z, self.vx, self.vy, self.vz, qw, qx, qy, qz,
         self.p, self.q, self.r) = (float(v) for v in s[:13])
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.qw, self.qx, self.qy, self.qz = qw * n, qx * n, qy * n, qz * n
        self.w = [float(v) for v in s[13:17]]
        self.on_ground = self.z >= 0.0 and abs(self.vz) == 0.0

    def set_attitude_euler(self, roll: float, pitch: float, yaw: float) -> None:
        """Set the attitude from ZYX Euler angles, rad."""
        self.qw, self.qx, self.qy, self.qz = quat_from_euler(roll, pitch, yaw)

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw), rad, ZYX."""
        return euler_from_quat(self.qw, self.qx, self.qy, self.qz)

    def specific_force_body(self) -> tuple[float, float, float]:
        """What an ideal accelerometer reads, body FRD, m/s^2: R^T (a - g); (0, 0, -g) at rest."""
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        ax, ay, az = self.accel_ned
        az -= G
        return (
            (1.0 - 2.0 * (qy * qy + qz * qz)) * ax + 2.0 * (qx * qy + qw * qz) * ay + 2.0 * (qx * qz - qw * qy) * az,
            2.0 * (qx * qy - qw * qz) * ax + (1.0 - 2.0 * (qx * qx + qz * qz)) * ay + 2.0 * (qy * qz + qw * qx) * az,
            2.0 * (qx * qz + qw * qy) * ax + 2.0 * (qy * qz - qw * qx) * ay + (1.0 - 2.0 * (qx * qx + qy * qy)) * az,
        )

    def thrust(self) -> float:
        """Current collective thrust, N."""
        w = self.w
        k = self._kT
        return k[0] * w[0] * w[0] + k[1] * w[1] * w[1] + k[2] * w[2] * w[2] + k[3] * w[3] * w[3]

    # -- the ODE (free flight) ------------------------------------------------------------------
    def derivative(self, state: Sequence[float], w_cmd: Sequence[float]) -> list[float]:
        """d(state)/dt in free flight (no ground), for checking the integrator (e.g. solve_ivp).

        Same model as :meth:`step`, with the motor lag as an ODE instead of its exact solution.
        """
        vx, vy, vz, qw, qx, qy, qz, p, q, r = (float(v) for v in state[3:13])
        w = [float(v) for v in state[13:17]]
        c = [self._clamp(v) for v in w_cmd]
        T, tx, ty, tz, ob = self._rotor_sums(w)
        d = self._rigid(vx, vy, vz, qw, qx, qy, qz, p, q, r, T, tx, ty, tz, ob, *self._force_terms())
        if self._tau > 0.0:
            dw = [(c[i] - w[i]) / self._tau for i in range(4)]
        else:  # instant motors: w is the (clamped) command, held constant
            dw = [0.0] * 4
        return [vx, vy, vz, *d, *dw]

    def _clamp(self, c: float) -> float:
        if not c > 0.0:  # also NaN
            return 0.0
        return c if c < self._w_max else self._w_max

    def _force_terms(self) -> tuple[float, float, float, float, float]:
        """(1/m, Fx, Fy, Fz, k_drag): external force plus the wind part of the drag, N."""
        kd = self.drag_coeff
        f, wv = self.ext_force_ned, self.wind_ned
        return 1.0 / self.mass, f[0] + kd * wv[0], f[1] + kd * wv[1], f[2] + kd * wv[2], kd

    def _rotor_sums(self, w: Sequence[float]) -> tuple[float, float, float, float, float]:
        """(thrust N, tau_x, tau_y, tau_z N m, Omega_bar rad/s) for rotor speeds w."""
        kT, kx, ky, kz, s = self._kT, self._kx, self._ky, self._kz, self._spin
        w1, w2, w3, w4 = w
        a, b, c, d = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        return (kT[0] * a + kT[1] * b + kT[2] * c + kT[3] * d,
                kx[0] * a + kx[1] * b + kx[2] * c + kx[3] * d,
                ky[0] * a + ky[1] * b + ky[2] * c + ky[3] * d,
                kz[0] * a + kz[1] * b + kz[2] * c + kz[3] * d,
                s[0] * w1 + s[1] * w2 + s[2] * w3 + s[3] * w4)

    def _rigid(self, vx, vy, vz, qw, qx, qy, qz, p, q, r, T, tx, ty, tz, ob, inv_m, fx, fy, fz, kd):
        """Derivatives of (v, quaternion, body rates) given rotor sums and force terms."""
        Ixx, Iyy, Izz, Jr = self._Ixx, self._Iyy, self._Izz, self._Jr
        tm = T * inv_m
        jo = Jr * ob
        return (
            -tm * 2.0 * (qx * qz + qw * qy) + (fx - kd * vx) * inv_m,
            -tm * 2.0 * (qy * qz - qw * qx) + (fy - kd * vy) * inv_m,
            -tm * (1.0 - 2.0 * (qx * qx + qy * qy)) + (fz - kd * vz) * inv_m + G,
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q - qx * r + qz * p),
            0.5 * (qw * r + qx * q - qy * p),
            (tx + (Iyy - Izz) * q * r + jo * q) / Ixx,
            (ty + (Izz - Ixx) * p * r - jo * p) / Iyy,
            (tz + (Ixx - Iyy) * p * q) / Izz,
        )

    # -- the step (hot path) --------------------------------------------------------------------
    def step(self, dt_s: float, w_cmd: Sequence[float]) -> None:
        """Advance dt_s seconds with rotor speed commands w_cmd (4 x rad/s, clamped to [0, w_max]).

        Ground contact at z = 0: while resting there and the net vertical force points down (or is
        zero), position is held, velocity and rates are zeroed, roll and pitch decay to 0 (yaw kept)
        and the total acceleration is 0; it lifts off once the free acceleration points up (thrust
        exceeds weight). A step that ends below ground is a touchdown: z = 0, velocity and rates
        zeroed (no bounce); ``accel_ned`` then reports the mean deceleration of that step.
        """
        wm = self._w_max
        c1, c2, c3, c4 = w_cmd
        if not c1 > 0.0: c1 = 0.0  # noqa: E701  (NaN -> 0)
        elif c1 > wm: c1 = wm  # noqa: E701
        if not c2 > 0.0: c2 = 0.0  # noqa: E701
        elif c2 > wm: c2 = wm  # noqa: E701
        if not c3 > 0.0: c3 = 0.0  # noqa: E701
        elif c3 > wm: c3 = wm  # noqa: E701
        if not c4 > 0.0: c4 = 0.0  # noqa: E701
        elif c4 > wm: c4 = wm  # noqa: E701

        # motor lag, exact over the step: w(t) = c + (w0 - c) exp(-t / tau)
        w = self.w
        w1, w2, w3, w4 = w
        if self._tau > 0.0:
            if dt_s != self._lag_dt:
                self._lag_dt = dt_s
                self._lag_half = math.exp(-0.5 * dt_s / self._tau)
                self._lag_full = self._lag_half * self._lag_half
            eh, ef = self._lag_half, self._lag_full
            m1, m2, m3, m4 = c1 + (w1 - c1) * eh, c2 + (w2 - c2) * eh, c3 + (w3 - c3) * eh, c4 + (w4 - c4) * eh
            e1, e2, e3, e4 = c1 + (w1 - c1) * ef, c2 + (w2 - c2) * ef, c3 + (w3 - c3) * ef, c4 + (w4 - c4) * ef
        else:
            w1, w2, w3, w4 = m1, m2, m3, m4 = e1, e2, e3, e4 = c1, c2, c3, c4
        w[0], w[1], w[2], w[3] = e1, e2, e3, e4

        kd = self.drag_coeff
        inv_m = 1.0 / self.mass
        f, wv = self.ext_force_ned, self.wind_ned
        fx, fy, fz = f[0] + kd * wv[0], f[1] + kd * wv[1], f[2] + kd * wv[2]

        vx, vy, vz = self.vx, self.vy, self.vz
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        p, q, r = self.p, self.q, self.r

        # rotor forces (thrust T, torques tx, ty, tz, gyroscopic Jr * Omega_bar) at t, t + h/2, t + h
        k0, k1, k2, k3 = self._kT
        x0, x1, x2, x3 = self._kx
        y0, y1, y2, y3 = self._ky
        z0, z1, z2, z3 = self._kz
        n0, n1, n2, n3 = self._spin
        Jr = self._Jr
        s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        T1 = k0 * s1 + k1 * s2 + k2 * s3 + k3 * s4
        tx1 = x0 * s1 + x1 * s2 + x2 * s3 + x3 * s4
        ty1 = y0 * s1 + y1 * s2 + y2 * s3 + y3 * s4
        tz1 = z0 * s1 + z1 * s2 + z2 * s3 + z3 * s4
        jo1 = Jr * (n0 * w1 + n1 * w2 + n2 * w3 + n3 * w4)
        if self.on_ground:
            if self.z < 0.0:  # placed in the air by hand
                self.on_ground = False
            else:
                az_free = (-T1 * (1.0 - 2.0 * (qx * qx + qy * qy)) + fz - kd * vz) * inv_m + G
                if az_free >= 0.0:
                    self._rest_on_ground(dt_s)
                    return
                self.on_ground = False  # lift-off

        # RK4. The stage derivatives below are _rigid() written out (the hot path: no calls,
        # no tuples); tests/test_dynamics.py checks step() against solve_ivp on derivative().
        h = dt_s
        h2 = 0.5 * h
        iIxx, iIyy, iIzz = self._iIxx, self._iIyy, self._iIzz
        cyz, czx, cxy = self._cyz, self._czx, self._cxy
        s1, s2, s3, s4 = m1 * m1, m2 * m2, m3 * m3, m4 * m4
        Tm = k0 * s1 + k1 * s2 + k2 * s3 + k3 * s4
        txm = x0 * s1 + x1 * s2 + x2 * s3 + x3 * s4
        tym = y0 * s1 + y1 * s2 + y2 * s3 + y3 * s4
        tzm = z0 * s1 + z1 * s2 + z2 * s3 + z3 * s4
        jom = Jr * (n0 * m1 + n1 * m2 + n2 * m3 + n3 * m4)
        s1, s2, s3, s4 = e1 * e1, e2 * e2, e3 * e3, e4 * e4
        T4 = k0 * s1 + k1 * s2 + k2 * s3 + k3 * s4
        tx4 = x0 * s1 + x1 * s2 + x2 * s3 + x3 * s4
        ty4 = y0 * s1 + y1 * s2 + y2 * s3 + y3 * s4
        tz4 = z0 * s1 + z1 * s2 + z2 * s3 + z3 * s4
        jo4 = Jr * (n0 * e1 + n1 * e2 + n2 * e3 + n3 * e4)
        tm = T1 * inv_m
        dvx1 = (fx - kd * vx) * inv_m - tm * 2.0 * (qx * qz + qw * qy)
        dvy1 = (fy - kd * vy) * inv_m - tm * 2.0 * (qy * qz - qw * qx)
        dvz1 = (fz - kd * vz) * inv_m - tm * (1.0 - 2.0 * (qx * qx + qy * qy)) + G
        dqw1 = -0.5 * (qx * p + qy * q + qz * r)
        dqx1 = 0.5 * (qw * p + qy * r - qz * q)
        dqy1 = 0.5 * (qw * q - qx * r + qz * p)
        dqz1 = 0.5 * (qw * r + qx * q - qy * p)
        dp1 = (tx1 + cyz * q * r + jo1 * q) * iIxx
        dq1 = (ty1 + czx * p * r - jo1 * p) * iIyy
        dr1 = (tz1 + cxy * p * q) * iIzz
        vx2 = vx + h2 * dvx1; vy2 = vy + h2 * dvy1; vz2 = vz + h2 * dvz1  # noqa: E702
        qw2 = qw + h2 * dqw1; qx2 = qx + h2 * dqx1; qy2 = qy + h2 * dqy1; qz2 = qz + h2 * dqz1  # noqa: E702
        p2 = p + h2 * dp1; q2 = q + h2 * dq1; r2 = r + h2 * dr1  # noqa: E702
        tm = Tm * inv_m
        dvx2 = (fx - kd * vx2) * inv_m - tm * 2.0 * (qx2 * qz2 + qw2 * qy2)
        dvy2 = (fy - kd * vy2) * inv_m - tm * 2.0 * (qy2 * qz2 - qw2 * qx2)
        dvz2 = (fz - kd * vz2) * inv_m - tm * (1.0 - 2.0 * (qx2 * qx2 + qy2 * qy2)) + G
        dqw2 = -0.5 * (qx2 * p2 + qy2 * q2 + qz2 * r2)
        dqx2 = 0.5 * (qw2 * p2 + qy2 * r2 - qz2 * q2)
        dqy2 = 0.5 * (qw2 * q2 - qx2 * r2 + qz2 * p2)
        dqz2 = 0.5 * (qw2 * r2 + qx2 * q2 - qy2 * p2)
        dp2 = (txm + cyz * q2 * r2 + jom * q2) * iIxx
        dq2 = (tym + czx * p2 * r2 - jom * p2) * iIyy
        dr2 = (tzm + cxy * p2 * q2) * iIzz
        vx3 = vx + h2 * dvx2; vy3 = vy + h2 * dvy2; vz3 = vz + h2 * dvz2  # noqa: E702
        qw3 = qw + h2 * dqw2; qx3 = qx + h2 * dqx2; qy3 = qy + h2 * dqy2; qz3 = qz + h2 * dqz2  # noqa: E702
        p3 = p + h2 * dp2; q3 = q + h2 * dq2; r3 = r + h2 * dr2  # noqa: E702
        tm = Tm * inv_m
        dvx3 = (fx - kd * vx3) * inv_m - tm * 2.0 * (qx3 * qz3 + qw3 * qy3)
        dvy3 = (fy - kd * vy3) * inv_m - tm * 2.0 * (qy3 * qz3 - qw3 * qx3)
        dvz3 = (fz - kd * vz3) * inv_m - tm * (1.0 - 2.0 * (qx3 * qx3 + qy3 * qy3)) + G
        dqw3 = -0.5 * (qx3 * p3 + qy3 * q3 + qz3 * r3)
        dqx3 = 0.5 * (qw3 * p3 + qy3 * r3 - qz3 * q3)
        dqy3 = 0.5 * (qw3 * q3 - qx3 * r3 + qz3 * p3)
        dqz3 = 0.5 * (qw3 * r3 + qx3 * q3 - qy3 * p3)
        dp3 = (txm + cyz * q3 * r3 + jom * q3) * iIxx
        dq3 = (tym + czx * p3 * r3 - jom * p3) * iIyy
        dr3 = (tzm + cxy * p3 * q3) * iIzz
        vx4 = vx + h * dvx3; vy4 = vy + h * dvy3; vz4 = vz + h * dvz3  # noqa: E702
        qw4 = qw + h * dqw3; qx4 = qx + h * dqx3; qy4 = qy + h * dqy3; qz4 = qz + h * dqz3  # noqa: E702
        p4 = p + h * dp3; q4 = q + h * dq3; r4 = r + h * dr3  # noqa: E702
        tm = T4 * inv_m
        dvx4 = (fx - kd * vx4) * inv_m - tm * 2.0 * (qx4 * qz4 + qw4 * qy4)
        dvy4 = (fy - kd * vy4) * inv_m - tm * 2.0 * (qy4 * qz4 - qw4 * qx4)
        dvz4 = (fz - kd * vz4) * inv_m - tm * (1.0 - 2.0 * (qx4 * qx4 + qy4 * qy4)) + G
        dqw4 = -0.5 * (qx4 * p4 + qy4 * q4 + qz4 * r4)
        dqx4 = 0.5 * (qw4 * p4 + qy4 * r4 - qz4 * q4)
        dqy4 = 0.5 * (qw4 * q4 - qx4 * r4 + qz4 * p4)
        dqz4 = 0.5 * (qw4 * r4 + qx4 * q4 - qy4 * p4)
        dp4 = (tx4 + cyz * q4 * r4 + jo4 * q4) * iIxx
        dq4 = (ty4 + czx * p4 * r4 - jo4 * p4) * iIyy
        dr4 = (tz4 + cxy * p4 * q4) * iIzz

        h6 = h / 6.0
        # position: dx/dt = v, so its stage slopes are the stage velocities
        self.x += h6 * (6.0 * vx + h * (dvx1 + dvx2 + dvx3))
        self.y += h6 * (6.0 * vy + h * (dvy1 + dvy2 + dvy3))
        z_new = self.z + h6 * (6.0 * vz + h * (dvz1 + dvz2 + dvz3))
        nvx = vx + h6 * (dvx1 + 2.0 * (dvx2 + dvx3) + dvx4)
        nvy = vy + h6 * (dvy1 + 2.0 * (dvy2 + dvy3) + dvy4)
        nvz = vz + h6 * (dvz1 + 2.0 * (dvz2 + dvz3) + dvz4)
        qw += h6 * (dqw1 + 2.0 * (dqw2 + dqw3) + dqw4)
        qx += h6 * (dqx1 + 2.0 * (dqx2 + dqx3) + dqx4)
        qy += h6 * (dqy1 + 2.0 * (dqy2 + dqy3) + dqy4)
        qz += h6 * (dqz1 + 2.0 * (dqz2 + dqz3) + dqz4)
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw *= n; qx *= n; qy *= n; qz *= n  # noqa: E702
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.p = p + h6 * (dp1 + 2.0 * (dp2 + dp3) + dp4)
        self.q = q + h6 * (dq1 + 2.0 * (dq2 + dq3) + dq4)
        self.r = r + h6 * (dr1 + 2.0 * (dr2 + dr3) + dr4)

        acc = self.accel_ned
        if z_new > 0.0:  # touchdown: stop on the ground, no bounce
            self.z = 0.0
            acc[0], acc[1], acc[2] = -vx / h, -vy / h, -vz / h
            self.vx = self.vy = self.vz = 0.0
            self.p = self.q = self.r = 0.0
            self.on_ground = True
            return
        self.z = z_new
        self.vx, self.vy, self.vz = nvx, nvy, nvz
        # total acceleration at the end state (the rotor speeds at the end are e1..e4)
        tm = T4 * inv_m
        acc[0] = -tm * 2.0 * (qx * qz + qw * qy) + (fx - kd * nvx) * inv_m
        acc[1] = -tm * 2.0 * (qy * qz - qw * qx) + (fy - kd * nvy) * inv_m
        acc[2] = -tm * (1.0 - 2.0 * (qx * qx + qy * qy)) + (fz - kd * nvz) * inv_m + G

    def _rest_on_ground(self, dt_s: float) -> None:
        """Held by the ground: no motion, roll and pitch decay to level, yaw kept."""
        self.z = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.p = self.q = self.r = 0.0
        acc = self.accel_ned
        acc[0] = acc[1] = acc[2] = 0.0
        if self.qx != 0.0 or self.qy != 0.0:
            roll, pitch, yaw = self.euler()
            k = math.exp(-dt_s / GROUND_LEVEL_TAU_S)
            roll *= k
            pitch *= k
            if abs(roll) < 1e-6 and abs(pitch) < 1e-6:
                roll = pitch = 0.0
            self.qw, self.qx, self.qy, self.qz = quat_from_euler(roll, pitch, yaw)
            if roll == 0.0 and pitch == 0.0:
                self.qx = self.qy = 0.0

