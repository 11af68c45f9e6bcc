"""The paper's controller: altitude ASMC with mass estimation + attitude SMC + a PD position loop.

``AsmcController(vehicle, store).update(est, ref, dt) -> Wrench`` (one reused Wrench):

1. altitude ASMC (:mod:`fc.control.altitude`, z up inside) -> U1 and m_hat;
2. horizontal loop (NED): ``v_sp = v_ref + MPC_XY_P (p_ref - p)`` (|v_sp| <= MPC_XY_VEL_MAX),
   ``a_sp = a_ref + MPC_XY_VEL_P_ACC (v_sp - v)``; converted to roll/pitch set-points with the
   altitude loop's commanded specific force ``w`` and the tilt limit (:mod:`fc.control.position`);
3. attitude SMC (:mod:`fc.control.attitude`) on the filtered roll/pitch set-points and the yaw
   reference -> torques.

A non-finite value in the estimate or the reference (or dt) leaves every state untouched and
returns the last wrench (``input_fault`` True): NaN never enters m_hat or a filter; the core
decides the failsafe. ``reset(est)`` starts from the current attitude with zero surfaces.
"""
from __future__ import annotations

import math

from fc.airframe import Vehicle
from fc.geometry import G
from fc.messages import Reference, StateEstimate, Wrench

from ._tunable import Tunable
from .altitude import AltitudeAsmc
from .attitude import AttitudeSmc
from .base import MixerFeedback
from .position import GZ_MIN

_atan = math.atan
_sin = math.sin
_cos = math.cos
_sqrt = math.sqrt
_tan = math.tan


class AsmcController(Tunable):
    """Adaptive sliding-mode controller (the paper). See the module docstring."""

    name = "asmc"
    has_mass_estimate = True
    _BIND = (
        ("MPC_XY_P", "kp_xy", 1.0, True),
        ("MPC_XY_VEL_P_ACC", "kv_xy", 1.0, True),
        ("MPC_XY_VEL_MAX", "vxy_max", 1.0, False),
        ("MPC_TILTMAX_AIR", "tilt_max", math.pi / 180.0, False),
        ("ASMC_XY_VEL_I", "ki_xy", 1.0, True),
        ("ASMC_XY_VEL_D", "kd_xy", 1.0, True),
        ("MPC_VELD_LP", "veld_lp", 1.0, False),
        ("ASMC_PAPER", "paper_p", 1.0, False),
    )

    def __init__(self, vehicle: Vehicle, store):
        self.vehicle = vehicle
        self.alt = AltitudeAsmc(vehicle.thrust_max, store, vehicle.motor_tau)
        self.att = AttitudeSmc(vehicle, store)
        self._bind_params(store)
        self.wrench = Wrench(thrust=self.alt.m_hat * G)
        self.feedback = MixerFeedback()  # the mixer's last result (ControlChain binds its mixer)
        self.input_fault = False
        self.tilt_limited = False
        self.acc_sp_x = self.acc_sp_y = 0.0
        self.ix = self.iy = 0.0  # horizontal velocity-error integrals, m/s^2 (NED)
        self._vdx = self._vdy = 0.0  # low-passed horizontal velocity derivatives, m/s^2
        self._vx0 = self._vy0 = 0.0
        self._p_last = self._q_last = self._r_last = math.nan
        self.roll_c = self.pitch_c = 0.0
        self._publish()

    def _publish(self) -> None:
        """Copy the surfaces and set-points the flight log reads every step into plain attributes
        (s_z m/s, s_roll / s_pitch / s_yaw rad/s, roll_d / pitch_d / yaw_d rad): an attribute
        read costs a fraction of a property call. ``roll_d`` / ``pitch_d`` are the attitude
        set-point the attitude loop receives (the position loop's output, ``roll_c`` / ``pitch_c``)
        before its set-point filter, as the PID's are: one definition for every controller (the
        bench's att_rmse). The filtered ones, which the SMC tracks, are ``att.roll_d`` / ``att.pitch_d``."""
        alt, att = self.alt, self.att
        self.s_z = alt.s
        self.s_roll = att.s_roll
        self.s_pitch = att.s_pitch
        self.s_yaw = att.s_yaw
        self.roll_d = self.roll_c
        self.pitch_d = self.pitch_c
        self.yaw_d = att.yaw_d

    def _derive(self) -> None:
        self._tan_tilt = _tan(self.tilt_max)
        self._ki = 0.0 if self.paper_p >= 0.5 else self.ki_xy  # the paper says nothing about x-y
        self._kd = 0.0 if self.paper_p >= 0.5 else self.kd_xy
        self._dt_d = -1.0

    # -- flags the core sets ------------------------------------------------------------------
    @property
    def adapt_enabled(self) -> bool:
        return self.alt.adapt_enabled

    @adapt_enabled.setter
    def adapt_enabled(self, v: bool) -> None:
        self.alt.adapt_enabled = bool(v)

    # -- logs -----------------------------------------------------------------------------------
    @property
    def mass_hat(self) -> float:
        return self.alt.m_hat

    @mass_hat.setter
    def mass_hat(self, m: float) -> None:
        self.alt.m_hat = self.alt._project(float(m))

    e_z = property(lambda self: self.alt.e)
    f_hat = property(lambda self: self.alt.f_hat)

    @property
    def hover_thrust_n(self) -> float:
        """The collective that holds a level hover, N: m_hat g - F_hat (the identified additive force
        is not mass: consumers of a hover thrust, the land detector and the blind landing, want this
        rather than mass_hat g)."""
        return self.alt.m_hat * G - self.alt.f_hat
    w_reg = property(lambda self: self.alt.w)
    u1 = property(lambda self: self.alt.u1)
    dm_hat = property(lambda self: self.alt.dm_hat)
    adapting = property(lambda self: self.alt.adapting)
    e_roll = property(lambda self: self.att.e_roll)
    e_pitch = property(lambda self: self.att.e_pitch)
    e_yaw = property(lambda self: self.att.e_yaw)

    # -------------------------------------------------------------------------------------------
    def reset(self, est: StateEstimate | None = None, keep_mass: bool = False,
              thrust: float | None = None) -> None:
        """Zero the surfaces and filters at the current attitude. m_hat goes back to ASMC_M0
        unless ``keep_mass``; with ``thrust`` (N) m_hat is set so that U1 = thrust (hand-over)."""
        self._snap_gains()
        self._running = False
        roll = pitch = 0.0
        if est is not None and (est.roll + est.pitch) - (est.roll + est.pitch) == 0.0:
            roll, pitch = est.roll, est.pitch
        cc = _cos(roll) * _cos(pitch)
        self.alt.reset(keep_mass=keep_mass, thrust=thrust, cc=cc)
        self.att.reset(roll, pitch)
        if est is not None and est.yaw - est.yaw == 0.0:
            self.att.yaw_d = est.yaw
        w = self.wrench
        w.thrust = self.alt.u1
        w.tx = w.ty = w.tz = 0.0
        self.input_fault = False
        self.ix = self.iy = 0.0
        self._vdx = self._vdy = 0.0
        if est is not None and (est.vx + est.vy) - (est.vx + est.vy) == 0.0:
            self._vx0, self._vy0 = est.vx, est.vy
        else:
            self._vx0 = self._vy0 = 0.0
        self.roll_c, self.pitch_c = roll, pitch
        self._publish()

    def update(self, est: StateEstimate, ref: Reference, dt: float) -> Wrench:
        x = est.x
        y = est.y
        z = est.z
        vx = est.vx
        vy = est.vy
        vz = est.vz
        roll = est.roll
        pitch = est.pitch
        dt = self._begin_step(est, ref, dt)
        if dt < 0.0:
            return self.wrench
        # 1. altitude (z up inside AltitudeAsmc: z_up = -z_ned)
        cc = _cos(roll) * _cos(pitch)
        alt = self.alt
        fb = self.feedback
        alt.thrust_limited = fb.thrust_cut  # the previous step's mixer result (anti-windup)
        self.att.freeze_i = fb.rp_cut  # roll / pitch cut: the attitude integrals hold
        u1 = alt.update(-z, -vz, -ref.z, -ref.vz, -ref.az, cc, dt, est.az_up)
        # 2. horizontal loop (NED)
        kp = self.kp_xy
        vsx = ref.vx + kp * (ref.x - x)
        vsy = ref.vy + kp * (ref.y - y)
        n2 = vsx * vsx + vsy * vsy
        vm = self.vxy_max
        if n2 > vm * vm:
            f = vm / _sqrt(n2)
            vsx *= f
            vsy *= f
        kv = self.kv_xy
        evx = vsx - vx
        evy = vsy - vy
        ax = ref.ax + kv * evx + self.ix
        ay = ref.ay + kv * evy + self.iy
        # bit-identical body rates mean the estimator is holding the last good IMU sample over bad
        # ones (it coasts on it): no new information for the derivative or the integral
        held = est.p == self._p_last and est.q == self._q_last and est.r == self._r_last
        self._p_last = est.p
        self._q_last = est.q
        self._r_last = est.r
        kd = self._kd
        if kd > 0.0 and not held:  # velocity-derivative damping (PX4's MPC_XY_VEL_D_ACC, low-passed at MPC_VELD_LP)
            if dt != self._dt_d:
                self._dt_d = dt
                self._al_v = 1.0 - math.exp(-6.283185307179586 * self.veld_lp * dt)
            al = self._al_v
            idt = 1.0 / dt
            vdx = self._vdx + al * ((vx - self._vx0) * idt - self._vdx)
            vdy = self._vdy + al * ((vy - self._vy0) * idt - self._vdy)
            self._vdx = vdx if (vdx > 1e-30 or vdx < -1e-30) else 0.0
            self._vdy = vdy if (vdy > 1e-30 or vdy < -1e-30) else 0.0
            ax -= kd * vdx
            ay -= kd * vdy
        self._vx0 = vx
        self._vy0 = vy
        self.acc_sp_x = ax
        self.acc_sp_y = ay
        # acceleration -> roll/pitch commands: fc.control.position.accel_to_attitude (limits, then
        # fc.geometry.roll_pitch_from_accel), inlined
        gz = alt.w  # commanded vertical specific force (m/s^2), g in hover
        if gz < GZ_MIN:
            gz = GZ_MIN
        lim = gz * self._tan_tilt
        n2 = ax * ax + ay * ay
        axl = ax
        ayl = ay
        if n2 > lim * lim:
            f = lim / _sqrt(n2)
            axl = ax * f
            ayl = ay * f
            self.tilt_limited = True
        else:
            self.tilt_limited = False
        ki = self._ki
        if ki > 0.0 and not held:
            # velocity integral with PX4's tracking anti-windup against the tilt limit (gain 2 / P),
            # itself bounded by what the tilt limit can hold
            arw = 2.0 / kv if kv > 1e-6 else 0.0
            ix = self.ix + ki * (evx - arw * (ax - axl)) * dt
            iy = self.iy + ki * (evy - arw * (ay - ayl)) * dt
            n2 = ix * ix + iy * iy
            if n2 > lim * lim:
                f = lim / _sqrt(n2)
                ix *= f
                iy *= f
            self.ix = ix
            self.iy = iy
        ax = axl
        ay = ayl
        yaw = est.yaw
        c = _cos(yaw)
        s = _sin(yaw)
        pitch_c = _atan((s * ay + c * ax) / -gz)
        roll_c = _atan((c * ay - s * ax) * _cos(pitch_c) / gz)
        self.roll_c = roll_c
        self.pitch_c = pitch_c
        # 3. attitude SMC
        att = self.att
        att.update(est, roll_c, pitch_c, ref.yaw, ref.yaw_rate, ref.yaw_acc, fb.omega_bar, dt)
        w = self.wrench
        w.thrust = u1
        w.tx = att.tx
        w.ty = att.ty
        w.tz = att.tz
        self._publish()
        return w


__all__ = ["AsmcController"]
