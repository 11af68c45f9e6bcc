"""PX4-style cascaded PID baseline on the same interfaces as the ASMC.

Structure and default gains are PX4's multicopter position / attitude / rate controllers
(``PositionControl``, ``AttitudeControl``, ``RateControl``)::

    v_sp  = v_ref + MPC_XY_P (p_ref - p)                      (|v_sp,xy| <= MPC_XY_VEL_MAX)
    v_sp,z= v_refz + MPC_Z_P (z_ref - z)                      (in [-MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN])
    a_sp  = a_ref + P_acc (v_sp - v) + I_acc int(v_sp - v) - D_acc dv/dt     (per axis, NED)
    thrust direction from (-a_x, -a_y, g), tilt-limited to MPC_TILTMAX_AIR (PX4 `limitTilt`)
    U1    = m_nom (g - a_z) / cos(tilt)                      (PX4: thr = (a_z - g) thr_hover / g / cos)
    rate_sp = MC_*_P (angle_d - angle)  (+ yaw-rate feed-forward), limited to MC_*RATE_MAX
    torque = scale_axis * (P e + I int(e) - D d(rate)/dt)    (PX4 normalised rate PID)

* Hover thrust: PX4's position controller scales the collective by a hover thrust ``h``
  (normalised): ``m_nom = h thrust_max / g``. It starts at MPC_THR_HOVER (0 = from the fc's
  initial mass guess ASMC_M0, the same guess the ASMC starts from: 0.499 for Table I).
  With ``MPC_USE_HTE`` = 1 (PX4's default; the ``px4_hte`` baseline) PX4's hover-thrust estimator
  (:mod:`fc.estimation.hover_thrust`) runs on the measured vertical acceleration and the allocated
  vertical thrust, and each valid estimate replaces ``h`` as in PX4's
  ``PositionControl::updateHoverThrust``: the vertical velocity integrator is compensated,
  ``i_z += (h_new - h) g / h_new``, so the thrust does not step. With ``MPC_USE_HTE`` = 0 (the
  ``pid`` baseline) ``h`` stays the nominal value and only the integrator absorbs a mass change.
  ``mass_hat`` is ``m_nom``, the mass the controller currently uses.
* PX4's rate loop works in *normalised* torque (1 = the full authority its control allocator gives
  that axis). Here the output is multiplied by this vehicle's authority per axis,
  :meth:`Mixer.torque_scale_px4` (PX4's column normalisation of the allocation pseudo-inverse),
  so MC_ROLLRATE_P = 0.15 means what it means on a PX4 vehicle: '+' Table I 0.844 N m (roll/pitch)
  and 0.0731 N m (yaw); quad-X 1.19 N m and 0.0731 N m.
* Anti-windup: vertical integrator frozen while the thrust is at a limit in the error's direction
  and bounded by g; horizontal integrators use PX4's tracking anti-windup (gain 2 / P_acc) against
  the tilt limit; rate integrators use PX4's i-factor, the MC_*R_INT_LIM bounds, and freeze while
  the mixer reports a cut on that axis group (``feedback.rp_cut`` / ``feedback.yaw_cut``: the chain's mixer).
* Bumpless MPC_THR_HOVER changes: the vertical integrator absorbs the change of m_nom (as PX4 does
  when its hover thrust estimate moves), so the thrust does not step.
"""
from __future__ import annotations

import math

from fc.airframe import Vehicle
from fc.estimation.hover_thrust import HoverThrustEstimator
from fc.geometry import PI, TWO_PI, G
from fc.messages import Reference, StateEstimate, Wrench
from fc.params import ParamDef

from ._tunable import Tunable
from .base import MixerFeedback
from .mixer import Mixer

_sqrt = math.sqrt
_cos = math.cos
_sin = math.sin
_atan = math.atan
_exp = math.exp
_rem = math.remainder
_NEG_PI = -PI
DEG = math.pi / 180.0
I_FACTOR_RATE = 400.0 * DEG  # PX4: integral reduced for rate errors approaching 400 deg/s
TINY = 1e-30  # decaying filter states below this are set to 0 (no subnormal floats)

PARAMS = [
    ParamDef("FC_CTRL", 0.0, 0.0, 1.0, "", "controller: 0 adaptive SMC (the paper), 1 PX4-style PID baseline"),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, 0.0, 10.0, "1/s^2", "PID: horizontal velocity integral gain"),
    ParamDef("MPC_XY_VEL_D_ACC", 0.2, 0.0, 2.0, "", "PID: horizontal velocity derivative gain"),
    ParamDef("MPC_Z_P", 1.0, 0.0, 5.0, "1/s", "PID: vertical position gain"),
    ParamDef("MPC_Z_VEL_P_ACC", 4.0, 0.0, 20.0, "1/s", "PID: vertical velocity proportional gain"),
    ParamDef("MPC_Z_VEL_I_ACC", 2.0, 0.0, 10.0, "1/s^2", "PID: vertical velocity integral gain"),
    ParamDef("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "PID: vertical velocity derivative gain"),
    ParamDef("MPC_THR_HOVER", 0.0, 0.0, 0.9, "",
             "PID: hover collective thrust / thrust_max; 0 = from the initial mass guess ASMC_M0 (0.499 for Table I)"),
    ParamDef("MPC_USE_HTE", 1.0, 0.0, 1.0, "",
             "PID: 1 (>= 0.5) use the hover thrust estimator's estimate (PX4 default; the px4_hte baseline), "
             "0 keep MPC_THR_HOVER (the pid baseline)"),
    ParamDef("MPC_VELD_LP", 5.0, 0.5, 50.0, "Hz", "PID: cut-off of the velocity-derivative low-pass"),
    ParamDef("MC_ROLL_P", 6.5, 0.0, 15.0, "1/s", "PID: roll angle gain"),
    ParamDef("MC_PITCH_P", 6.5, 0.0, 15.0, "1/s", "PID: pitch angle gain"),
    ParamDef("MC_YAW_P", 2.8, 0.0, 10.0, "1/s", "PID: yaw angle gain"),
    ParamDef("MC_ROLLRATE_P", 0.15, 0.0, 1.0, "", "PID: roll rate P (PX4 normalised torque per rad/s)"),
    ParamDef("MC_ROLLRATE_I", 0.2, 0.0, 2.0, "", "PID: roll rate I (PX4 normalised)"),
    ParamDef("MC_ROLLRATE_D", 0.003, 0.0, 0.05, "", "PID: roll rate D (PX4 normalised)"),
    ParamDef("MC_PITCHRATE_P", 0.15, 0.0, 1.0, "", "PID: pitch rate P (PX4 normalised)"),
    ParamDef("MC_PITCHRATE_I", 0.2, 0.0, 2.0, "", "PID: pitch rate I (PX4 normalised)"),
    ParamDef("MC_PITCHRATE_D", 0.003, 0.0, 0.05, "", "PID: pitch rate D (PX4 normalised)"),
    ParamDef("MC_YAWRATE_P", 0.2, 0.0, 1.0, "", "PID: yaw rate P (PX4 normalised)"),
    ParamDef("MC_YAWRATE_I", 0.1, 0.0, 2.0, "", "PID: yaw rate I (PX4 normalised)"),
    ParamDef("MC_YAWRATE_D", 0.0, 0.0, 0.05, "", "PID: yaw rate D (PX4 normalised)"),
    ParamDef("MC_ROLLRATE_MAX", 220.0, 10.0, 1800.0, "deg/s", "PID: maximum roll rate set-point"),
    ParamDef("MC_PITCHRATE_MAX", 220.0, 10.0, 1800.0, "deg/s", "PID: maximum pitch rate set-point"),
    ParamDef("MC_YAWRATE_MAX", 200.0, 10.0, 1800.0, "deg/s", "PID: maximum yaw rate set-point"),
    ParamDef("MC_RR_INT_LIM", 0.3, 0.0, 1.0, "", "PID: roll rate integrator limit (normalised torque)"),
    ParamDef("MC_PR_INT_LIM", 0.3, 0.0, 1.0, "", "PID: pitch rate integrator limit (normalised torque)"),
    ParamDef("MC_YR_INT_LIM", 0.3, 0.0, 1.0, "", "PID: yaw rate integrator limit (normalised torque)"),
    ParamDef("MC_DTERM_CUTOFF", 30.0, 1.0, 200.0, "Hz", "PID: cut-off of the rate-derivative low-pass"),
]


class PidController(Tunable):
    """PX4-style cascade. ``update(est, ref, dt) -> Wrench``, ``mass_hat`` (nominal), ``reset``."""

    name = "pid"
    has_mass_estimate = False
    # interface parity with the ASMC for loggers (no sliding surfaces, no adaptation here)
    s_z = s_roll = s_pitch = s_yaw = 0.0
    dm_hat = 0.0
    adapting = False
    _BIND = (
        ("MPC_USE_HTE", "use_hte_p", 1.0, False),
        ("ASMC_M0", "m0", 1.0, False),
        ("MPC_XY_P", "kp_xy", 1.0, True),
        ("MPC_XY_VEL_P_ACC", "kv_xy", 1.0, True),
        ("MPC_XY_VEL_I_ACC", "ki_xy", 1.0, True),
        ("MPC_XY_VEL_D_ACC", "kd_xy", 1.0, True),
        ("MPC_Z_P", "kp_z", 1.0, True),
        ("MPC_Z_VEL_P_ACC", "kv_z", 1.0, True),
        ("MPC_Z_VEL_I_ACC", "ki_z", 1.0, True),
        ("MPC_Z_VEL_D_ACC", "kd_z", 1.0, True),
        ("MPC_THR_HOVER", "thr_hover", 1.0, False),
        ("MPC_VELD_LP", "veld_lp", 1.0, False),
        ("MPC_XY_VEL_MAX", "vxy_max", 1.0, False),
        ("MPC_Z_VEL_MAX_UP", "vz_up", 1.0, False),
        ("MPC_Z_VEL_MAX_DN", "vz_dn", 1.0, False),
        ("MPC_TILTMAX_AIR", "tilt_max", DEG, False),
        ("MPC_THR_MIN", "thr_min", 1.0, False),
        ("MC_ROLL_P", "ka_r", 1.0, True),
        ("MC_PITCH_P", "ka_p", 1.0, True),
        ("MC_YAW_P", "ka_y", 1.0, True),
        ("MC_ROLLRATE_P", "rp_r", 1.0, True),
        ("MC_ROLLRATE_I", "ri_r", 1.0, True),
        ("MC_ROLLRATE_D", "rd_r", 1.0, True),
        ("MC_PITCHRATE_P", "rp_p", 1.0, True),
        ("MC_PITCHRATE_I", "ri_p", 1.0, True),
        ("MC_PITCHRATE_D", "rd_p", 1.0, True),
        ("MC_YAWRATE_P", "rp_y", 1.0, True),
        ("MC_YAWRATE_I", "ri_y", 1.0, True),
        ("MC_YAWRATE_D", "rd_y", 1.0, True),
        ("MC_ROLLRATE_MAX", "rmax_r", DEG, False),
        ("MC_PITCHRATE_MAX", "rmax_p", DEG, False),
        ("MC_YAWRATE_MAX", "rmax_y", DEG, False),
        ("MC_RR_INT_LIM", "ilim_r", 1.0, False),
        ("MC_PR_INT_LIM", "ilim_p", 1.0, False),
        ("MC_YR_INT_LIM", "ilim_y", 1.0, False),
        ("MC_DTERM_CUTOFF", "dterm_hz", 1.0, False),
    )

    def __init__(self, vehicle: Vehicle, store):
        self.vehicle = vehicle
        self.thrust_max = vehicle.thrust_max
        self.scale_r, self.scale_p, self.scale_y = Mixer(vehicle).torque_scale_px4()
        self._dt = -1.0
        self.m_nom = vehicle.mass
        self.hover_thrust = 0.5  # PX4 PositionControl::_hover_thrust (normalised collective)
        self.hte = None
        self._bind_params(store)
        self.hover_thrust = self._thr_hover0()
        self.m_nom = self.hover_thrust * self.thrust_max / G
        self.hte = HoverThrustEstimator(store, self.hover_thrust)
        self.wrench = Wrench()
        self.adapt_enabled = True  # the land detector's "airborne" (False = landed), as for the ASMC
        self.feedback = MixerFeedback()  # the mixer's last result (ControlChain binds its mixer)
        self.hte_fused = False
        self.input_fault = False
        self._az_last = 0.0
        self.reset()

    def _thr_hover0(self) -> float:
        """MPC_THR_HOVER, or (0) the hover thrust of the initial mass guess ASMC_M0."""
        h = self.thr_hover if self.thr_hover > 0.0 else self.m0 * G / self.thrust_max
        return 0.05 if h < 0.05 else (0.9 if h > 0.9 else h)

    @property
    def use_hte(self) -> bool:
        """True when the hover thrust estimator's estimate is used (MPC_USE_HTE)."""
        return self.use_hte_p >= 0.5

    def _derive(self) -> None:
        self._tan_tilt = math.tan(self.tilt_max)
        self._dt = -1.0

    def _set_hover_thrust(self, h_new: float, bumpless: bool) -> None:
        """Replace the hover thrust; ``bumpless``: the vertical integrator absorbs it (exact: the
        thrust of the last step is unchanged)."""
        m_old = self.m_nom
        m_new = h_new * self.thrust_max / G
        if bumpless and self._running and m_new > 0.0:
            iz = self.iz + (G - self._az_last) * (1.0 - m_old / m_new)
            self.iz = G if iz > G else (-G if iz < -G else iz)
            self._az_last = G - (G - self._az_last) * m_old / m_new
        self.hover_thrust = h_new
        self.m_nom = m_new

    def _on_param_applied(self, attr: str) -> None:
        if attr in ("thr_hover", "m0", "use_hte_p") and self.hte is not None:
            h0 = self._thr_hover0()
            self.hte.set_thr_hover(h0)
            # PX4: MPC_THR_HOVER reaches the position controller only without the estimator
            if not self.use_hte and h0 != self.hover_thrust:
                self._set_hover_thrust(h0, bumpless=True)

    @property
    def mass_hat(self) -> float:
        return self.m_nom

    @property
    def hover_thrust_n(self) -> float:
        """The collective it takes for a level hover, N (h thrust_max)."""
        return self.hover_thrust * self.thrust_max

    def reset(self, est: StateEstimate | None = None, keep_mass: bool = False,
              thrust: float | None = None) -> None:
        """Integrators to zero (or, with ``thrust``, the vertical one such that U1 = thrust).

        ``keep_mass`` False (disarmed): the hover thrust goes back to its initial value (MPC_THR_HOVER
        or ASMC_M0, as the ASMC's m_hat goes back to ASMC_M0) and the hover thrust estimator is reset
        (PX4 resets it while disarmed). True (armed on the ground): both kept, the estimator is
        told the vehicle has landed."""
        self._snap_gains()
        self._running = False
        hte = self.hte
        if not keep_mass:
            h0 = self._thr_hover0()
            self.hover_thrust = h0
            self.m_nom = h0 * self.thrust_max / G
            hte.set_thr_hover(h0)
            hte.reset()
        else:
            hte.in_air = False
            hte.valid = False
            hte._valid_since = -1.0
        self.hte_fused = False
        self.ix = self.iy = self.iz = 0.0
        if thrust is not None and thrust - thrust == 0.0 and self.m_nom > 0.0:
            iz = G - thrust / self.m_nom
            self.iz = G if iz > G else (-G if iz < -G else iz)
        self.ir = self.ip = self.iyaw = 0.0
        self._vdx = self._vdy = self._vdz = 0.0
        self._dp = self._dq = self._dr = 0.0
        ok = est is not None
        if ok:
            vals = (est.vx, est.vy, est.vz, est.p, est.q, est.r, est.roll, est.pitch, est.yaw)
            ok = all(v - v == 0.0 for v in vals)
        if ok:
            self._vx0, self._vy0, self._vz0 = est.vx, est.vy, est.vz
            self._p0, self._q0, self._r0 = est.p, est.q, est.r
            self.roll_d, self.pitch_d, self.yaw_d = est.roll, est.pitch, est.yaw
        else:
            self._vx0 = self._vy0 = self._vz0 = 0.0
            self._p0 = self._q0 = self._r0 = 0.0
            self.roll_d = self.pitch_d = self.yaw_d = 0.0
        self._az_last = self.iz
        w = self.wrench
        w.thrust = self.m_nom * (G - self.iz)
        w.tx = w.ty = w.tz = 0.0
        self.u1 = w.thrust
        self.e_z = 0.0
        self.input_fault = False

    def update(self, est: StateEstimate, ref: Reference, dt: float) -> Wrench:
        x = est.x
        y = est.y
        z = est.z
        vx = est.vx
        vy = est.vy
        vz = est.vz
        roll = est.roll
        pitch = est.pitch
        yaw = est.yaw
        dt = self._begin_step(est, ref, dt)
        if dt < 0.0:
            return self.wrench
        if dt != self._dt:
            self._dt = dt
            self._al_v = 1.0 - _exp(-TWO_PI * self.veld_lp * dt)
            self._al_d = 1.0 - _exp(-TWO_PI * self.dterm_hz * dt)
        # ---- PX4's hover thrust estimator: the vertical thrust that acted over this step (the
        # last command, or what the mixer allocated of it), rotated to the vertical
        ach = self.feedback.achieved
        t_last = ach.thrust if ach is not None else self.wrench.thrust
        hte = self.hte
        fused = hte.update(dt, True, not self.adapt_enabled, -z, vz, _sqrt(vx * vx + vy * vy),
                           est.az_up, t_last * _cos(roll) * _cos(pitch) / self.thrust_max)
        self.hte_fused = fused
        if fused and hte.valid and self.use_hte:
            h = hte.hover_thrust
            if h != self.hover_thrust:  # PX4 PositionControl::updateHoverThrust
                h = 0.05 if h < 0.05 else (0.9 if h > 0.9 else h)
                iz = self.iz + (h - self.hover_thrust) * (G / h)
                self.iz = G if iz > G else (-G if iz < -G else iz)
                self.hover_thrust = h
                self.m_nom = h * self.thrust_max / G
        # ---- position P -> velocity set-point
        kp = self.kp_xy
        vsx = ref.vx + kp * (ref.x - x)
        vsy = ref.vy + kp * (ref.y - y)
        n2 = vsx * vsx + vsy * vsy
        vm = self.vxy_max
        if n2 > vm * vm:
            f = vm / _sqrt(n2)
            vsx *= f
            vsy *= f
        vsz = ref.vz + self.kp_z * (ref.z - z)
        if vsz < -self.vz_up:
            vsz = -self.vz_up
        elif vsz > self.vz_dn:
            vsz = self.vz_dn
        # ---- velocity derivative (low-passed numerical derivative, PX4 MPC_VELD_LP)
        al = self._al_v
        idt = 1.0 / dt
        vdx = self._vdx + al * ((vx - self._vx0) * idt - self._vdx)
        vdy = self._vdy + al * ((vy - self._vy0) * idt - self._vdy)
        vdz = self._vdz + al * ((vz - self._vz0) * idt - self._vdz)
        # flush decaying states to zero before they turn subnormal (x86 subnormals are ~100x slower)
        self._vdx = vdx if (vdx > TINY or vdx < -TINY) else 0.0
        self._vdy = vdy if (vdy > TINY or vdy < -TINY) else 0.0
        self._vdz = vdz if (vdz > TINY or vdz < -TINY) else 0.0
        self._vx0 = vx
        self._vy0 = vy
        self._vz0 = vz
        # ---- velocity PID -> acceleration set-point (NED)
        evx = vsx - vx
        evy = vsy - vy
        evz = vsz - vz
        kv = self.kv_xy
        kd = self.kd_xy
        ax = ref.ax + kv * evx + self.ix - kd * self._vdx
        ay = ref.ay + kv * evy + self.iy - kd * self._vdy
        az = ref.az + self.kv_z * evz + self.iz - self.kd_z * self._vdz
        self._az_last = az
        # ---- thrust direction from (-ax, -ay, g), tilt-limited; collective from the vertical demand
        lim = G * self._tan_tilt
        ah2 = ax * ax + ay * ay
        axl = ax
        ayl = ay
        if ah2 > lim * lim:
            f = lim / _sqrt(ah2)
            axl = ax * f
            ayl = ay * f
            ah2 = lim * lim
        cos_tilt = G / _sqrt(ah2 + G * G)
        u1 = self.m_nom * (G - az) / cos_tilt
        u1_min = self.thr_min * self.thrust_max
        at_min = u1 <= u1_min
        at_max = u1 >= self.thrust_max
        if at_min:
            u1 = u1_min
        elif at_max:
            u1 = self.thrust_max
        # ---- integrators (PX4 anti-windup)
        if not ((at_min and evz >= 0.0) or (at_max and evz <= 0.0)):
            iz = self.iz + self.ki_z * evz * dt
            self.iz = G if iz > G else (-G if iz < -G else iz)
        arw = 2.0 / kv if kv > 1e-6 else 0.0
        ki = self.ki_xy
        self.ix += ki * (evx - arw * (ax - axl)) * dt
        self.iy += ki * (evy - arw * (ay - ayl)) * dt
        # ---- attitude set-point from the thrust direction and the yaw reference
        # (fc.geometry.roll_pitch_from_accel(axl, ayl, G, yaw), inlined)
        c = _cos(yaw)
        s = _sin(yaw)
        axh = c * axl + s * ayl
        ayh = c * ayl - s * axl
        pitch_d = _atan(-axh / G)
        roll_d = _atan(ayh * _cos(pitch_d) / G)
        yaw_d = ref.yaw
        self.roll_d = roll_d
        self.pitch_d = pitch_d
        self.yaw_d = yaw_d
        # ---- attitude P -> rate set-points (small angles: Euler-angle errors as body-rate demands)
        m = self.rmax_r
        ps = self.ka_r * (roll_d - roll)
        ps = m if ps > m else (-m if ps < -m else ps)
        m = self.rmax_p
        qs = self.ka_p * (pitch_d - pitch)
        qs = m if qs > m else (-m if qs < -m else qs)
        m = self.rmax_y
        e = _rem(yaw_d - yaw, TWO_PI)  # fc.geometry.wrap_pi, inlined
        if e == _NEG_PI:
            e = PI
        rs = self.ka_y * e + ref.yaw_rate
        rs = m if rs > m else (-m if rs < -m else rs)
        # ---- rate PID (PX4 normalised torque), D on the measured rate
        self._rate_loop(est, ps, qs, rs, dt)
        w = self.wrench
        w.thrust = u1
        self.u1 = u1
        self.e_z = ref.z - z  # altitude error in the paper's z-up sense: (-z) - (-z_ref)
        return w

    # -- attitude ownership (offboard attitude / rate targets, ALTCTL) --------------------------
    # update() inlines the attitude part for speed; these paths run only while a user owns the attitude
    def _pre(self, est, dt: float) -> None:
        if dt != self._dt:
            self._dt = dt
            self._al_v = 1.0 - _exp(-TWO_PI * self.veld_lp * dt)
            self._al_d = 1.0 - _exp(-TWO_PI * self.dterm_hz * dt)
        ach = self.feedback.achieved
        t_last = ach.thrust if ach is not None else self.wrench.thrust
        z, vx, vy, vz = est.z, est.vx, est.vy, est.vz
        hte = self.hte
        fused = hte.update(dt, True, not self.adapt_enabled, -z, vz, _sqrt(vx * vx + vy * vy),
                           est.az_up, t_last * _cos(est.roll) * _cos(est.pitch) / self.thrust_max)
        self.hte_fused = fused
        if fused and hte.valid and self.use_hte:
            h = hte.hover_thrust
            if h != self.hover_thrust:
                h = 0.05 if h < 0.05 else (0.9 if h > 0.9 else h)
                iz = self.iz + (h - self.hover_thrust) * (G / h)
                self.iz = G if iz > G else (-G if iz < -G else iz)
                self.hover_thrust = h
                self.m_nom = h * self.thrust_max / G
        # the horizontal loop is open: its integrals are kept, its derivative states follow
        self._vx0 = vx
        self._vy0 = vy

    def _collective(self, est, ref, thrust: float, cos_tilt: float, dt: float) -> float:
        """The user's collective (N, clamped to [0, thrust_max]), or (NaN) PX4's vertical cascade on
        the reference with the tilt ``cos_tilt`` of the attitude set-point (ALTCTL)."""
        tm = self.thrust_max
        if thrust == thrust:
            u1 = 0.0 if thrust < 0.0 else (tm if thrust > tm else thrust)
            self._vz0 = est.vz
            self.u1 = u1
            self.e_z = 0.0
            return u1
        z, vz = est.z, est.vz
        vsz = ref.vz + self.kp_z * (ref.z - z)
        if vsz < -self.vz_up:
            vsz = -self.vz_up
        elif vsz > self.vz_dn:
            vsz = self.vz_dn
        vdz = self._vdz + self._al_v * ((vz - self._vz0) / dt - self._vdz)
        self._vdz = vdz if (vdz > TINY or vdz < -TINY) else 0.0
        self._vz0 = vz
        evz = vsz - vz
        az = ref.az + self.kv_z * evz + self.iz - self.kd_z * self._vdz
        self._az_last = az
        if cos_tilt < 0.5:
            cos_tilt = 0.5
        u1 = self.m_nom * (G - az) / cos_tilt
        u1_min = self.thr_min * tm
        at_min = u1 <= u1_min
        at_max = u1 >= tm
        if at_min:
            u1 = u1_min
        elif at_max:
            u1 = tm
        if not ((at_min and evz >= 0.0) or (at_max and evz <= 0.0)):
            iz = self.iz + self.ki_z * evz * dt
            self.iz = G if iz > G else (-G if iz < -G else iz)
        self.u1 = u1
        self.e_z = ref.z - z
        return u1

    def _rate_loop(self, est, ps: float, qs: float, rs: float, dt: float) -> None:
        """PX4's rate PID on the body-rate set-points (rad/s), D on the measured rate: fills the wrench torques."""
        p, q, r = est.p, est.q, est.r
        idt = 1.0 / dt
        ald = self._al_d
        dp = self._dp + ald * ((p - self._p0) * idt - self._dp)
        dq = self._dq + ald * ((q - self._q0) * idt - self._dq)
        dr = self._dr + ald * ((r - self._r0) * idt - self._dr)
        self._dp = dp if (dp > TINY or dp < -TINY) else 0.0
        self._dq = dq if (dq > TINY or dq < -TINY) else 0.0
        self._dr = dr if (dr > TINY or dr < -TINY) else 0.0
        self._p0 = p
        self._q0 = q
        self._r0 = r
        ep = ps - p
        eq = qs - q
        er = rs - r
        tn_r = self.rp_r * ep + self.ir - self.rd_r * self._dp
        tn_p = self.rp_p * eq + self.ip - self.rd_p * self._dq
        tn_y = self.rp_y * er + self.iyaw - self.rd_y * self._dr
        if not self.feedback.rp_cut:
            f = ep / I_FACTOR_RATE
            f = 1.0 - f * f
            if f > 0.0:
                v = self.ir + f * self.ri_r * ep * dt
                m = self.ilim_r
                self.ir = m if v > m else (-m if v < -m else v)
            f = eq / I_FACTOR_RATE
            f = 1.0 - f * f
            if f > 0.0:
                v = self.ip + f * self.ri_p * eq * dt
                m = self.ilim_p
                self.ip = m if v > m else (-m if v < -m else v)
        if not self.feedback.yaw_cut:
            f = er / I_FACTOR_RATE
            f = 1.0 - f * f
            if f > 0.0:
                v = self.iyaw + f * self.ri_y * er * dt
                m = self.ilim_y
                self.iyaw = m if v > m else (-m if v < -m else v)
        w = self.wrench
        w.tx = tn_r * self.scale_r
        w.ty = tn_p * self.scale_p
        w.tz = tn_y * self.scale_y

    def update_attitude(self, est: StateEstimate, ref: Reference, roll: float, pitch: float, thrust: float,
                        dt: float) -> Wrench:
        """PX4's attitude P and rate PID on ``roll`` / ``pitch`` (rad FRD) and the reference's heading;
        the collective is ``thrust`` (N) or, NaN, the vertical cascade on ``ref`` (ALTCTL)."""
        dt = self._begin_step(est, ref, dt)
        if dt < 0.0 or (roll + pitch) - (roll + pitch) != 0.0:
            self.input_fault = True
            return self.wrench
        self._pre(est, dt)
        u1 = self._collective(est, ref, thrust, _cos(roll) * _cos(pitch), dt)
        self.roll_d, self.pitch_d, self.yaw_d = roll, pitch, ref.yaw
        m = self.rmax_r
        ps = self.ka_r * (roll - est.roll)
        ps = m if ps > m else (-m if ps < -m else ps)
        m = self.rmax_p
        qs = self.ka_p * (pitch - est.pitch)
        qs = m if qs > m else (-m if qs < -m else qs)
        m = self.rmax_y
        e = _rem(ref.yaw - est.yaw, TWO_PI)
        if e == _NEG_PI:
            e = PI
        rs = self.ka_y * e + ref.yaw_rate
        rs = m if rs > m else (-m if rs < -m else rs)
        self._rate_loop(est, ps, qs, rs, dt)
        self.wrench.thrust = u1
        return self.wrench

    def update_rates(self, est: StateEstimate, ref: Reference, p: float, q: float, r: float, thrust: float,
                     dt: float) -> Wrench:
        """PX4's rate PID on the body rates ``p, q, r`` (rad/s FRD); the collective as in update_attitude."""
        dt = self._begin_step(est, ref, dt)
        if dt < 0.0 or (p + q + r) - (p + q + r) != 0.0:
            self.input_fault = True
            return self.wrench
        self._pre(est, dt)
        u1 = self._collective(est, ref, thrust, _cos(est.roll) * _cos(est.pitch), dt)
        self.roll_d, self.pitch_d, self.yaw_d = est.roll, est.pitch, est.yaw
        self._rate_loop(est, p, q, r, dt)
        self.wrench.thrust = u1
        return self.wrench

    def resume(self, est: StateEstimate, thrust: float | None = None) -> None:
        """The position loops take over again: the vertical integrator starts so that the collective
        is ``thrust`` (N) at zero error (PX4's takeoff from a manual thrust likewise), the hover
        thrust and its estimator, the horizontal and rate integrators are kept."""
        if thrust is not None and thrust - thrust == 0.0 and self.m_nom > 0.0:
            iz = G - thrust / self.m_nom
            self.iz = G if iz > G else (-G if iz < -G else iz)
            self._az_last = self.iz
        if est is not None and (est.vx + est.vy + est.vz) - (est.vx + est.vy + est.vz) == 0.0:
            self._vx0, self._vy0, self._vz0 = est.vx, est.vy, est.vz
