"""Navigation behaviours -> Setpoint: idle, hold, take-off, land, go-to (mission legs, reposition,
RTL legs), offboard; the land (ground-contact) detector. No I/O, no mode logic: the commander
decides *which* behaviour runs, this module decides *where* the vehicle should be (missions:
fc/mission_runner.py; return to launch: fc/rtl.py).

All positions NED metres in the estimator's local frame, yaw radians, time in simulated seconds.
Moving targets are ramped here (take-off climb, landing descent, a "carrot" along each leg) so the
controller always sees a reachable setpoint with a velocity feed-forward, whatever smoothing its
reference generator adds on top.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc.geometry import wrap_pi
from fc.messages import Setpoint, StateEstimate

NAN = math.nan

IDLE, HOLD, TAKEOFF, LAND, GOTO, OFFBOARD = "IDLE", "HOLD", "TAKEOFF", "LAND", "GOTO", "OFFBOARD"

# how far the take-off / landing ramps may run ahead of the vehicle, m
CLIMB_LEAD_M = 1.0
DESCENT_LEAD_M = 0.5
TKO_ACC = 1.0  # m/s^2: the take-off ramp accelerates to MPC_TKO_SPEED and brakes to the target at this
# ground contact: setpoint at least this far below the vehicle (NED z_sp - z), m
CONTACT_ERR_M = 0.3
CONTACT_T_THR = 0.8  # LAND, the descent stopped: thrust below this fraction of hover = ground contact
YAW_TIMEOUT_S = 5.0


def finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


@dataclass(slots=True)
class OffboardTarget:
    """The last offboard setpoint, resolved to absolute local NED at reception."""

    x: float = NAN
    y: float = NAN
    z: float = NAN
    vx: float = NAN
    vy: float = NAN
    vz: float = NAN
    yaw: float = NAN
    yaw_rate: float = NAN
    time_us: int = -1


class Navigator:
    """Runs one behaviour at a time and fills one reused :class:`Setpoint`."""

    def __init__(self, store):
        self.store = store
        self.sp = Setpoint()
        self.behaviour = IDLE
        self.reached = False  # the current behaviour's target is reached (take-off, go-to, hold)
        self.ground_time = 0.0  # s the ground-contact conditions have held (land detector)
        self._descent_seen = False  # LAND: the descent has been under way (|vz| above LNDMC_Z_VEL_MAX)
        self.offboard = OffboardTarget()
        # target / ramp state
        self._x = self._y = self._z = self._yaw = NAN
        self._zr = NAN  # ramped z
        self._vzr = 0.0
        self._speed_xy = NAN
        self._vz_max = NAN
        self._acc_rad = NAN
        self._yaw_t = 0.0
        self._yaw_fixed = False
        self._p0 = (0.0, 0.0, 0.0)
        self._u = (0.0, 0.0, 0.0)
        self._len = 0.0
        self._s = 0.0

    # --- behaviours --------------------------------------------------------------------------
    def idle(self, est: StateEstimate) -> None:
        self.behaviour = IDLE
        self.reached = False
        self.ground_time = 0.0

    def hold(self, est: StateEstimate, x: float = NAN, y: float = NAN, z: float = NAN, yaw: float = NAN) -> None:
        self._yaw = yaw if math.isfinite(yaw) else self._kept_yaw(est)
        self.behaviour = HOLD
        self._x = x if math.isfinite(x) else est.x
        self._y = y if math.isfinite(y) else est.y
        self._z = z if math.isfinite(z) else est.z
        self.reached = False
        self.ground_time = 0.0

    def takeoff(self, est: StateEstimate, z_target: float, yaw: float = NAN) -> None:
        yaw = yaw if math.isfinite(yaw) else self._kept_yaw(est)
        self.behaviour = TAKEOFF
        self._x, self._y = est.x, est.y
        self._z = z_target
        self._zr = est.z
        self._vzr = 0.0  # the take-off ramp's climb rate, m/s (up)
        self._yaw = yaw
        self.reached = False
        self.ground_time = 0.0

    def land(self, est: StateEstimate, x: float = NAN, y: float = NAN) -> None:
        self._yaw = self._kept_yaw(est)
        self.behaviour = LAND
        self._x = x if math.isfinite(x) else est.x
        self._y = y if math.isfinite(y) else est.y
        self._zr = est.z
        self.reached = False
        self.ground_time = 0.0
        self._descent_seen = False

    def goto(self, est: StateEstimate, x: float, y: float, z: float, speed_xy: float = NAN,
             yaw: float = NAN, acc_rad: float = NAN, start: tuple | None = None, vz_max: float = NAN) -> None:
        """Fly a straight leg from ``start`` (default: the current setpoint if holding, else the
        current position) to (x, y, z); NaN coordinates keep the current one. ``speed_xy`` and
        ``vz_max`` (m/s; NaN: MPC_XY_CRUISE, MPC_Z_V_AUTO) limit the speed along it."""
        if start is None:
            if self.behaviour in (HOLD, GOTO) and finite(self.sp.x, self.sp.y, self.sp.z):
                start = (self.sp.x, self.sp.y, self.sp.z)
            else:
                start = (est.x, est.y, est.z)
        x = x if math.isfinite(x) else start[0]
        y = y if math.isfinite(y) else start[1]
        z = z if math.isfinite(z) else start[2]
        self._yaw = yaw if math.isfinite(yaw) else self._kept_yaw(est)
        self._yaw_fixed = math.isfinite(yaw)
        self.behaviour = GOTO
        self._p0 = start
        d = (x - start[0], y - start[1], z - start[2])
        self._len = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        self._u = (d[0] / self._len, d[1] / self._len, d[2] / self._len) if self._len > 1e-6 else (0.0, 0.0, 0.0)
        self._s = 0.0
        self._x, self._y, self._z = x, y, z
        self._speed_xy = speed_xy if (math.isfinite(speed_xy) and speed_xy > 0) else self.store.get("MPC_XY_CRUISE")
        self._vz_max = vz_max if (math.isfinite(vz_max) and vz_max > 0) else NAN
        self._acc_rad = acc_rad if (math.isfinite(acc_rad) and acc_rad > 0) else self.store.get("NAV_ACC_RAD")
        self._yaw_t = 0.0
        self.reached = False
        self.ground_time = 0.0

    def yaw_setpoint(self, est: StateEstimate) -> float:
        """The heading the vehicle is asked to hold now (rad)."""
        return self._kept_yaw(est)

    def set_yaw(self, yaw: float) -> None:
        """A new heading for the current hold or leg (rad; CONDITION_YAW turns with it)."""
        if math.isfinite(yaw):
            self._yaw = yaw

    def set_speed(self, speed_xy: float) -> None:
        """Change the horizontal speed of the current leg (DO_CHANGE_SPEED)."""
        if math.isfinite(speed_xy) and speed_xy > 0:
            self._speed_xy = speed_xy

    def _kept_yaw(self, est: StateEstimate) -> float:
        """Keep the heading setpoint across behaviours while flying; take the estimate after idle."""
        if self.behaviour != IDLE and math.isfinite(self._yaw):
            return self._yaw
        return est.yaw

    def start_offboard(self, est: StateEstimate) -> None:
        self._yaw = self._kept_yaw(est)
        self.behaviour = OFFBOARD
        self.reached = False
        self.ground_time = 0.0

    @property
    def target(self) -> tuple[float, float, float]:
        return self._x, self._y, self._z

    # --- the step ----------------------------------------------------------------------------
    def update(self, dt: float, est: StateEstimate, thrust_ratio: float = NAN) -> Setpoint:
        """One step. ``thrust_ratio``: the controller's collective thrust over its estimated hover
        thrust (NaN if unknown), for the land detector."""
        sp = self.sp
        sp.idle = False
        sp.vx = sp.vy = sp.vz = NAN
        sp.yaw_rate = NAN
        sp.max_speed_xy = NAN
        b = self.behaviour
        if b == IDLE:
            sp.idle = True
            sp.x, sp.y, sp.z, sp.yaw = est.x, est.y, est.z, est.yaw
            self.ground_time = 0.0
            return sp
        if b == HOLD:
            sp.x, sp.y, sp.z, sp.yaw = self._x, self._y, self._z, self._yaw
            self.reached = (math.hypot(est.x - self._x, est.y - self._y) < self.store.get("NAV_ACC_RAD")
                            and abs(est.z - self._z) < self.store.get("NAV_MC_ALT_RAD"))
        elif b == TAKEOFF:
            v = self.store.get("MPC_TKO_SPEED")
            if self._zr > self._z:  # still climbing (NED: target is more negative)
                # a monotone ramp at MPC_TKO_SPEED that starts and stops at TKO_ACC (it never passes
                # the target), with its own velocity as feed-forward: the reference follows a smooth
                # trajectory exactly (docs/CONTROL.md) and does not overshoot
                d = self._zr - self._z
                vr = min(v, self._vzr + TKO_ACC * dt, math.sqrt(2.0 * TKO_ACC * d))
                zr = max(self._z, min(self._zr, max(self._zr - vr * dt, est.z - CLIMB_LEAD_M)))
                self._vzr = (self._zr - zr) / dt if dt > 0.0 else 0.0
                self._zr = zr
                sp.vz = -self._vzr if zr > self._z else NAN
            sp.x, sp.y, sp.z, sp.yaw = self._x, self._y, self._zr, self._yaw
            self.reached = self._zr <= self._z and abs(est.z - self._z) < self.store.get("NAV_MC_ALT_RAD")
        elif b == LAND:
            v = self.store.get("MPC_LAND_SPEED")
            self._zr = min(self._zr + v * dt, est.z + DESCENT_LEAD_M)
            sp.x, sp.y, sp.z, sp.yaw = self._x, self._y, self._zr, self._yaw
            sp.vz = v
        elif b == GOTO:
            self._goto_step(dt, est, sp)
        elif b == OFFBOARD:
            ob = self.offboard
            sp.x, sp.y, sp.z = ob.x, ob.y, ob.z
            sp.vx, sp.vy, sp.vz = ob.vx, ob.vy, ob.vz
            # an axis with neither position nor velocity holds where it was
            if not math.isfinite(sp.x) and not math.isfinite(sp.vx):
                sp.vx = 0.0
            if not math.isfinite(sp.y) and not math.isfinite(sp.vy):
                sp.vy = 0.0
            if not math.isfinite(sp.z) and not math.isfinite(sp.vz):
                sp.vz = 0.0
            if math.isfinite(ob.yaw):
                self._yaw = ob.yaw
            elif math.isfinite(ob.yaw_rate):
                self._yaw = wrap_pi(self._yaw + ob.yaw_rate * dt)
            sp.yaw = self._yaw
            sp.yaw_rate = ob.yaw_rate
        self._land_detector(dt, est, sp, thrust_ratio)
        return sp

    def _goto_step(self, dt: float, est: StateEstimate, sp: Setpoint) -> None:
        ux, uy, uz = self._u
        L = self._len
        if L > 1e-6:
            # speed along the line so that neither the horizontal nor the vertical limit is exceeded
            hxy = math.hypot(ux, uy)
            vz_max = self._vz_max if self._vz_max == self._vz_max else self.store.get("MPC_Z_V_AUTO")
            v = min(self._speed_xy / hxy if hxy > 1e-6 else math.inf, vz_max / abs(uz) if abs(uz) > 1e-6 else math.inf)
            p0 = self._p0
            s_proj = (est.x - p0[0]) * ux + (est.y - p0[1]) * uy + (est.z - p0[2]) * uz
            lead = max(1.0, v)
            self._s = min(L, self._s + v * dt, max(s_proj, 0.0) + lead)
            s = self._s
            sp.x, sp.y, sp.z = p0[0] + ux * s, p0[1] + uy * s, p0[2] + uz * s
            if s < L:
                sp.vx, sp.vy, sp.vz = ux * v, uy * v, uz * v
            sp.max_speed_xy = self._speed_xy
        else:
            sp.x, sp.y, sp.z = self._x, self._y, self._z
        sp.yaw = self._yaw
        at_end = self._s >= L - 1e-9
        pos_ok = (math.hypot(est.x - self._x, est.y - self._y) < self._acc_rad
                  and abs(est.z - self._z) < self.store.get("NAV_MC_ALT_RAD"))
        yaw_ok = True
        if self._yaw_fixed and at_end and pos_ok:
            yaw_ok = abs(wrap_pi(est.yaw - self._yaw)) < math.radians(self.store.get("MIS_YAW_ERR"))
            if not yaw_ok:
                self._yaw_t += dt
                yaw_ok = self._yaw_t > YAW_TIMEOUT_S
        self.reached = at_end and pos_ok and yaw_ok

    def _land_detector(self, dt: float, est: StateEstimate, sp: Setpoint, thrust_ratio: float) -> None:
        """Ground contact (PX4's land detector, simplified): the setpoint asks to go down (position
        below the vehicle, a descent velocity, or LAND) AND the controller's thrust has fallen well
        below hover (the ground carries the weight). Low thrust is required in every case, as in
        PX4: a vehicle that hovers 'still' while its setpoint is below it is merely starting a
        descent (a false landing here idled the motors in the air). Horizontal speed must be low.
        This also works while the estimated vertical speed still lags the touchdown. A take-off
        never counts."""
        if self.behaviour == TAKEOFF:
            self.ground_time = 0.0
            return
        if math.isfinite(sp.z):
            pushing_down = sp.z - est.z > CONTACT_ERR_M
        else:
            pushing_down = math.isfinite(sp.vz) and sp.vz > 0.1
        slow_xy = math.hypot(est.vx, est.vy) < self.store.get("LNDMC_XY_VEL_MAX")
        low_thrust = thrust_ratio < self.store.get("LNDMC_LOW_T_THR") and slow_xy  # False for NaN
        landing = self.behaviour == LAND
        descending = pushing_down or landing  # LAND always commands a descent
        if descending and not low_thrust:
            # PX4's "hit ground": a descent that is asked for (LAND's, once it was under way; or a
            # setpoint CONTACT_ERR_M below the vehicle, in any mode) has stopped while the thrust
            # is below what hovering needs: something carries the weight. (A vehicle starting its
            # LAND descent has not been under way yet; one stopped in the air by its own thrust is
            # at hover thrust.) Thrust below CONTACT_T_THR of hover for LNDMC_TRIG_TIME at
            # |vz| < LNDMC_Z_VEL_MAX cannot happen in free air: the vehicle would accelerate down
            # at 2 m/s^2 and be past that speed within 0.25 s.
            zv = self.store.get("LNDMC_Z_VEL_MAX")
            if est.vz > zv:
                self._descent_seen = True
            low_thrust = ((self._descent_seen or pushing_down) and -zv < est.vz < zv
                          and thrust_ratio < CONTACT_T_THR and slow_xy)
        if descending and low_thrust:
            self.ground_time += dt
        else:
            self.ground_time = 0.0

    @property
    def on_ground_detected(self) -> bool:
        return self.ground_time >= self.store.get("LNDMC_TRIG_TIME")
