"""Reference generator: step setpoints -> smooth (position, velocity, acceleration) references.

Per axis group (x-y together, z, yaw) the reference is built in two stages:

1. **Carrot** (velocity- and acceleration-limited, time-optimal-like): a point ``c`` moving toward
   the setpoint with velocity ``v_c`` that follows ``v* = sqrt_controller(e)`` (ArduPilot's shape:
   linear ``k e`` near the target, ``sqrt(2 a (|e| - a/2k^2))`` beyond, so it brakes at exactly the
   acceleration limit ``a``), clamped to the velocity limit; ``v_c`` moves toward ``v*`` by at most
   ``a dt`` per step. The carrot never passes the target, so for a step setpoint it is monotone.
   With a NaN position in the Setpoint the axis is velocity-controlled: ``v*`` is the commanded
   velocity (NaN: 0, i.e. brake and hold) and the carrot integrates it.
2. **Critically damped 2nd-order filter** ``wn^2 / (s + wn)^2`` on the carrot, integrated
   semi-implicitly (``a = wn^2 (c - y) - 2 wn v; v += a dt; y += v dt``), whose state is the
   reference: ``p = y``, ``v``, ``a``. So ``v`` is exactly the discrete derivative of ``p`` and ``a``
   that of ``v`` (no position/velocity inconsistency for the SMC). For ``h = wn dt <= 0.5`` the
   discrete poles are real and positive (trace^2 - 4 det = 4h^3 + h^4 > 0), so the impulse
   response is non-negative with unit gain: (i) a monotone carrot gives a monotone reference:
   **no overshoot**; (ii) ``|v| <= max |v_c|`` and ``|a| <= max |a_c|``: the velocity and
   acceleration limits hold for the reference itself; (iii) the jerk is bounded by
   ``(2/e) wn a_max``; we choose ``wn = e J / (2 a_max)`` so that ``|jerk| <= J = MPC_JERK_AUTO``
   (``wn dt`` is capped at 0.5).

The carrot's linear gain is ``k = wn``. When the Setpoint carries a velocity feed-forward together
with a position (a streamed trajectory), the carrot follows it (``v* = v_ff + sqrt_ctrl(e)``) and
the filter input is led by ``(2/wn) v_ff`` so that a constant-velocity trajectory is tracked
without the filter's lag.

Limits: MPC_XY_VEL_MAX (or the Setpoint's ``max_speed_xy`` if lower), MPC_Z_VEL_MAX_UP / _DN,
MPC_ACC_HOR, MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX (NED: "up" is negative z), MPC_YAWRAUTO_MAX and
REF_YAW_ACC for yaw. Yaw errors are wrapped to [-pi, pi]; the yaw states are kept unwrapped
internally and the output ``Reference.yaw`` is wrapped. NaN yaw (and NaN yaw_rate) holds the heading.

``reset(est)`` starts every stage at the current estimate (position, velocity, heading; zero
acceleration): no step on arming, take-off or a mode change. ``Setpoint.idle`` resets every step.
Non-finite setpoint fields are treated as NaN (not commanded); a non-finite estimate never enters
the states.
"""
from __future__ import annotations

import math

from fc.geometry import PI, TWO_PI
from fc.messages import Reference, Setpoint, StateEstimate
from fc.params import ParamDef

from ._tunable import Tunable

_sqrt = math.sqrt
_exp = math.exp
_rem = math.remainder  # with the -pi fix-up below: fc.geometry.wrap_pi, inlined
_NEG_PI = -PI
_E = math.e
DEG = math.pi / 180.0
DT_MAX = 0.05  # s: larger steps are integrated as 50 ms (lockstep never sends such gaps)
_EPS = 1e-7  # m (rad): a filter this close to its carrot, and
_EPS_V = 1e-7  # m/s (rad/s): this slow, is snapped onto it (settled)
H_MAX = 0.5  # cap of wn dt for the semi-implicit filters
_SENTINEL = 1e308  # target key of a velocity-controlled axis
_EPS_C2 = 1e-18  # (m)^2: a carrot this close to its target, and
_EPS_V2 = 1e-12  # (m/s)^2: this slow, is put on it

PARAMS = [
    ParamDef("MPC_XY_VEL_MAX", 5.0, 0.2, 20.0, "m/s", "maximum horizontal speed of the reference and the position loop"),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, 0.2, 8.0, "m/s", "maximum climb rate of the reference"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, 0.2, 4.0, "m/s", "maximum descent rate of the reference"),
    ParamDef("MPC_ACC_HOR", 3.0, 0.2, 10.0, "m/s^2", "maximum horizontal acceleration of the reference"),
    ParamDef("MPC_ACC_UP_MAX", 4.0, 0.2, 8.0, "m/s^2", "maximum upward acceleration of the reference"),
    ParamDef("MPC_ACC_DOWN_MAX", 3.0, 0.2, 8.0, "m/s^2", "maximum downward acceleration of the reference"),
    ParamDef("MPC_JERK_AUTO", 8.0, 0.5, 80.0, "m/s^3",
             "jerk bound of the reference; sets the smoothing filter wn = e J / (2 a_max)"),
    ParamDef("MPC_YAWRAUTO_MAX", 45.0, 5.0, 360.0, "deg/s", "maximum yaw rate of the reference"),
    ParamDef("REF_YAW_ACC", 90.0, 5.0, 2000.0, "deg/s^2", "maximum yaw acceleration of the reference"),
    ParamDef("REF_YAW_WN", 3.0, 0.3, 30.0, "rad/s", "natural frequency of the yaw reference smoothing filter"),
]


def sqrt_controller(e: float, k: float, a: float) -> float:
    """ArduPilot's sqrt controller: velocity toward a target e away, braking at acceleration a."""
    ld = a / (k * k)
    if e > ld:
        return _sqrt(2.0 * a * (e - 0.5 * ld))
    if e < -ld:
        return -_sqrt(2.0 * a * (-e - 0.5 * ld))
    return k * e


class ReferenceGenerator(Tunable):
    """``update(sp, est, dt) -> Reference`` (one reused instance), ``reset(est)``, ``ref``."""

    _BIND = (
        ("MPC_XY_VEL_MAX", "vxy_max", 1.0, False),
        ("MPC_Z_VEL_MAX_UP", "vz_up", 1.0, False),
        ("MPC_Z_VEL_MAX_DN", "vz_dn", 1.0, False),
        ("MPC_ACC_HOR", "a_xy", 1.0, False),
        ("MPC_ACC_UP_MAX", "a_up", 1.0, False),
        ("MPC_ACC_DOWN_MAX", "a_dn", 1.0, False),
        ("MPC_JERK_AUTO", "jerk", 1.0, False),
        ("MPC_YAWRAUTO_MAX", "r_max", DEG, False),
        ("REF_YAW_ACC", "r_acc", DEG, False),
        ("REF_YAW_WN", "wn_yaw", 1.0, False),
    )

    def __init__(self, store):
        self.ref = Reference()
        self._dt = -1.0
        # states: carrot (c, v_c), filter (y1, y) per axis; feed-forward leads (rate-limited)
        self._cx = self._cy = self._cz = 0.0
        self._cvx = self._cvy = self._cvz = 0.0
        self._x = self._y = self._z = 0.0
        self._vx = self._vy = self._vz = 0.0  # filter (= reference) velocities
        self._lx = self._ly = self._lz = 0.0
        self._cpsi = self._cr = self._psi = self._r = 0.0
        self._lr = 0.0
        self._xy_settled = self._z_settled = self._yaw_settled = False
        self._kx = self._ky = self._kz = self._kyaw = _SENTINEL
        self.initialised = False
        self._bind_params(store)

    def _derive(self) -> None:
        self.wn_xy = _E * self.jerk / (2.0 * self.a_xy)
        self.wn_z = _E * self.jerk / (2.0 * max(self.a_up, self.a_dn))
        # sqrt-controller linear-zone distances a / k^2 (k = wn) and lead factors 2 / wn
        self._ld_xy = self.a_xy / (self.wn_xy * self.wn_xy)
        self._ld_up = self.a_up / (self.wn_z * self.wn_z)
        self._ld_dn = self.a_dn / (self.wn_z * self.wn_z)
        self._ld_yaw = self.r_acc / (self.wn_yaw * self.wn_yaw)
        self._dt = -1.0  # recompute the filter factors
        self._xy_settled = self._z_settled = self._yaw_settled = False

    def _factors(self, dt: float) -> None:
        self._dt = dt
        self._k_xy = min(self.wn_xy, H_MAX / dt)
        self._k_z = min(self.wn_z, H_MAX / dt)
        self._k_yaw = min(self.wn_yaw, H_MAX / dt)

    def rest_point_xy(self) -> tuple[float, float]:
        """Where the horizontal reference comes to rest if its target were put there now (local
        NED, m): the carrot braking at MPC_ACC_HOR from its velocity, c + v_c |v_c| / (2 a) (the
        filter follows the carrot without overshoot). NaN before the reference runs."""
        if not self._running:
            return math.nan, math.nan
        vx, vy = self._cvx, self._cvy
        k = math.hypot(vx, vy) / (2.0 * self.a_xy)
        return self._cx + vx * k, self._cy + vy * k

    # -------------------------------------------------------------------------------------
    def reset(self, est: StateEstimate | None = None) -> Reference:
        """Start the reference at the current state (position, velocity, heading, zero accel)."""
        self._snap_gains()
        self._running = False
        if est is not None:
            x, y, z, vx, vy, vz, yaw, r = est.x, est.y, est.z, est.vx, est.vy, est.vz, est.yaw, est.r
            chk = x + y + z + vx + vy + vz + yaw + r
            if chk - chk == 0.0:
                w = self.wn_xy
                self._x, self._vx, self._cx, self._cvx = x, vx, x + 2.0 * vx / w, vx
                self._y, self._vy, self._cy, self._cvy = y, vy, y + 2.0 * vy / w, vy
                w = self.wn_z
                self._z, self._vz, self._cz, self._cvz = z, vz, z + 2.0 * vz / w, vz
                w = self.wn_yaw
                yaw = _rem(yaw, TWO_PI)
                if yaw == _NEG_PI:
                    yaw = PI
                self._psi, self._r, self._cpsi, self._cr = yaw, r, yaw + 2.0 * r / w, r
                self.initialised = True
        self._lx = self._ly = self._lz = self._lr = 0.0
        self._xy_settled = self._z_settled = self._yaw_settled = False
        ref = self.ref
        ref.x, ref.y, ref.z = self._x, self._y, self._z
        ref.vx, ref.vy, ref.vz = self._vx, self._vy, self._vz
        ref.ax = ref.ay = ref.az = 0.0
        ref.yaw = self._psi
        ref.yaw_rate = self._r
        ref.yaw_acc = 0.0
        return self.ref

    # -------------------------------------------------------------------------------------
    def update(self, sp: Setpoint, est: StateEstimate, dt: float) -> Reference:
        if sp.idle or not self.initialised:
            return self.reset(est)
        if not (dt > 0.0):  # also catches NaN
            return self.ref
        if dt > DT_MAX:
            dt = DT_MAX
        self._running = True
        if self._slewing:
            self._slew(dt)
        if dt != self._dt:
            self._factors(dt)
        # Fast path: an axis group whose carrot rests on an unchanged target, with no velocity
        # command, and whose filter has converged (states snapped onto the carrot) is skipped.
        # (x == x is False only for NaN; a velocity-controlled axis has the key _SENTINEL.)
        sx = sp.x
        sy = sp.y
        kx = sx if sx - sx == 0.0 else _SENTINEL
        ky = sy if sy - sy == 0.0 else _SENTINEL
        v1 = sp.vx
        v2 = sp.vy
        if not (self._xy_settled and kx == self._kx and ky == self._ky
                and not (v1 == v1 and v1 != 0.0) and not (v2 == v2 and v2 != 0.0)):
            self._upd_xy(sp, dt, kx, ky)
        sz = sp.z
        kz = sz if sz - sz == 0.0 else _SENTINEL
        v1 = sp.vz
        if not (self._z_settled and kz == self._kz and not (v1 == v1 and v1 != 0.0)):
            self._upd_z(sp, dt, kz)
        s1 = sp.yaw
        k1 = s1 if s1 - s1 == 0.0 else _SENTINEL
        v1 = sp.yaw_rate
        if not (self._yaw_settled and k1 == self._kyaw and not (v1 == v1 and v1 != 0.0)):
            self._upd_yaw(sp, dt, k1)
        return self.ref

    # -------------------------------------------------------------------------------------
    def _upd_xy(self, sp: Setpoint, dt: float, kx: float, ky: float) -> None:
        sx = sp.x
        sy = sp.y
        px = kx != _SENTINEL  # position-controlled axes
        py = ky != _SENTINEL
        fvx = sp.vx
        fvy = sp.vy
        if fvx - fvx != 0.0:
            fvx = 0.0
        if fvy - fvy != 0.0:
            fvy = 0.0
        vmax = self.vxy_max
        ms = sp.max_speed_xy
        if ms - ms == 0.0 and 0.0 < ms < vmax:
            vmax = ms
        a = self.a_xy
        k = self.wn_xy
        ld = self._ld_xy
        cx = self._cx
        cy = self._cy
        ex = sx - cx if px else 0.0
        ey = sy - cy if py else 0.0
        ffx = fvx if px else 0.0  # feed-forward (only with a position); else the command
        ffy = fvy if py else 0.0
        d = 0.0
        if px and py:  # 2-D: shape the distance, keep the straight line
            d = _sqrt(ex * ex + ey * ey)
            if d > 1e-12:
                if d > ld:
                    f = _sqrt(2.0 * a * (d - 0.5 * ld)) / d
                else:
                    f = k
                vsx = ex * f + fvx
                vsy = ey * f + fvy
            else:
                vsx = fvx
                vsy = fvy
        else:
            if px:
                if ex > ld:
                    vsx = _sqrt(2.0 * a * (ex - 0.5 * ld)) + fvx
                elif ex < -ld:
                    vsx = fvx - _sqrt(2.0 * a * (-ex - 0.5 * ld))
                else:
                    vsx = k * ex + fvx
            else:
                vsx = fvx
            if py:
                if ey > ld:
                    vsy = _sqrt(2.0 * a * (ey - 0.5 * ld)) + fvy
                elif ey < -ld:
                    vsy = fvy - _sqrt(2.0 * a * (-ey - 0.5 * ld))
                else:
                    vsy = k * ey + fvy
            else:
                vsy = fvy
        n2 = vsx * vsx + vsy * vsy
        if n2 > vmax * vmax:
            f = vmax / _sqrt(n2)
            vsx *= f
            vsy *= f
        cvx = self._cvx
        cvy = self._cvy
        dvx = vsx - cvx
        dvy = vsy - cvy
        n2 = dvx * dvx + dvy * dvy
        adt = a * dt
        if n2 > adt * adt:
            f = adt / _sqrt(n2)
            dvx *= f
            dvy *= f
        cvx += dvx
        cvy += dvy
        stx = cvx * dt
        sty = cvy * dt
        # never pass a position target (plain steps only: with feed-forward the target moves),
        # and put the carrot on it once it has (asymptotically) arrived
        if px and py:
            if ffx == 0.0 and ffy == 0.0 and (
                    (d > 0.0 and ex * stx + ey * sty >= d * d)
                    or (d * d < _EPS_C2 and cvx * cvx + cvy * cvy < _EPS_V2)):
                cx = sx
                cy = sy
                cvx = cvy = 0.0
            else:
                cx += stx
                cy += sty
        else:
            if px and ffx == 0.0 and ((ex != 0.0 and ex * stx >= ex * ex)
                                      or (ex * ex < _EPS_C2 and cvx * cvx < _EPS_V2)):
                cx = sx
                cvx = 0.0
            else:
                cx += stx
            if py and ffy == 0.0 and ((ey != 0.0 and ey * sty >= ey * ey)
                                      or (ey * ey < _EPS_C2 and cvy * cvy < _EPS_V2)):
                cy = sy
                cvy = 0.0
            else:
                cy += sty
        self._cx = cx
        self._cy = cy
        self._cvx = cvx
        self._cvy = cvy
        # lead for the feed-forward, rate limited like the carrot velocity
        lx = self._lx
        ly = self._ly
        lx0 = lx
        ly0 = ly
        if lx != ffx:
            d1 = ffx - lx
            lx += adt if d1 > adt else (-adt if d1 < -adt else d1)
            self._lx = lx
        if ly != ffy:
            d1 = ffy - ly
            ly += adt if d1 > adt else (-adt if d1 < -adt else d1)
            self._ly = ly
        # critically damped filter, semi-implicit (see the module docstring)
        k = self._k_xy
        lead = 2.0 / k
        kk = k * k
        k2 = 2.0 * k
        x = self._x
        vx = self._vx
        # the lead (2/wn) v_ff + (1/wn^2) dv_ff/dt is the filter's inverse on the feed-forward: a
        # smooth streamed trajectory (position, velocity) is tracked exactly, without lag or overshoot
        ax = kk * (cx + lead * lx - x) - k2 * vx + (lx - lx0) / dt
        vx += ax * dt
        x += vx * dt
        y = self._y
        vy = self._vy
        ay = kk * (cy + lead * ly - y) - k2 * vy + (ly - ly0) / dt
        vy += ay * dt
        y += vy * dt
        # settled? (no command, carrot at rest, filter converged): snap and skip from now on
        if (cvx == 0.0 and cvy == 0.0 and lx == 0.0 and ly == 0.0 and fvx == 0.0 and fvy == 0.0
                and (not px or cx == sx) and (not py or cy == sy)
                and -_EPS < x - cx < _EPS and -_EPS_V < vx < _EPS_V
                and -_EPS < y - cy < _EPS and -_EPS_V < vy < _EPS_V):
            x = cx
            y = cy
            vx = vy = ax = ay = 0.0
            self._xy_settled = True
            self._kx = kx
            self._ky = ky
        else:
            self._xy_settled = False
        self._x = x
        self._vx = vx
        self._y = y
        self._vy = vy
        ref = self.ref
        ref.x = x
        ref.y = y
        ref.vx = vx
        ref.vy = vy
        ref.ax = ax
        ref.ay = ay

    def _upd_z(self, sp: Setpoint, dt: float, kz: float) -> None:
        # NED: up is negative z. The carrot brakes a climb (ez < 0) with the downward limit.
        sz = sp.z
        pz = kz != _SENTINEL
        fvz = sp.vz
        if fvz - fvz != 0.0:
            fvz = 0.0
        k = self.wn_z
        cz = self._cz
        ez = sz - cz if pz else 0.0
        ffz = fvz if pz else 0.0
        if pz:
            if ez < 0.0:
                a = self.a_dn
                ld = self._ld_dn
            else:
                a = self.a_up
                ld = self._ld_up
            if ez > ld:
                vsz = _sqrt(2.0 * a * (ez - 0.5 * ld)) + fvz
            elif ez < -ld:
                vsz = fvz - _sqrt(2.0 * a * (-ez - 0.5 * ld))
            else:
                vsz = k * ez + fvz
        else:
            vsz = fvz
        if vsz < -self.vz_up:
            vsz = -self.vz_up
        elif vsz > self.vz_dn:
            vsz = self.vz_dn
        cvz = self._cvz
        dv = vsz - cvz
        lo = -self.a_up * dt
        hi = self.a_dn * dt
        cvz += lo if dv < lo else (hi if dv > hi else dv)
        st = cvz * dt
        if pz and ffz == 0.0 and ((ez != 0.0 and ez * st >= ez * ez)
                                  or (ez * ez < _EPS_C2 and cvz * cvz < _EPS_V2)):
            cz = sz
            cvz = 0.0
        else:
            cz += st
        self._cz = cz
        self._cvz = cvz
        lz = self._lz
        lz0 = lz
        if lz != ffz:
            d1 = ffz - lz
            lz += hi if d1 > hi else (lo if d1 < lo else d1)
            self._lz = lz
        k = self._k_z
        z = self._z
        vz = self._vz
        az = k * k * (cz + (2.0 / k) * lz - z) - 2.0 * k * vz + (lz - lz0) / dt
        vz += az * dt
        z += vz * dt
        if (cvz == 0.0 and lz == 0.0 and fvz == 0.0 and (not pz or cz == sz)
                and -_EPS < z - cz < _EPS and -_EPS_V < vz < _EPS_V):
            z = cz
            vz = az = 0.0
            self._z_settled = True
            self._kz = kz
        else:
            self._z_settled = False
        self._z = z
        self._vz = vz
        ref = self.ref
        ref.z = z
        ref.vz = vz
        ref.az = az

    def _upd_yaw(self, sp: Setpoint, dt: float, kyaw: float) -> None:
        # wrapped errors; carrot and filter states unwrapped (re-based together when large)
        syaw = sp.yaw
        pyaw = kyaw != _SENTINEL
        fr = sp.yaw_rate
        if fr - fr != 0.0:
            fr = 0.0
        k = self.wn_yaw
        cpsi = self._cpsi
        e = _rem(syaw - cpsi, TWO_PI) if pyaw else 0.0
        if e == _NEG_PI:
            e = PI
        ffr = fr if pyaw else 0.0
        if pyaw:
            a = self.r_acc
            ld = self._ld_yaw
            if e > ld:
                vsr = _sqrt(2.0 * a * (e - 0.5 * ld)) + fr
            elif e < -ld:
                vsr = fr - _sqrt(2.0 * a * (-e - 0.5 * ld))
            else:
                vsr = k * e + fr
        else:
            vsr = fr
        rmax = self.r_max
        if vsr > rmax:
            vsr = rmax
        elif vsr < -rmax:
            vsr = -rmax
        adt = self.r_acc * dt
        cr = self._cr
        dv = vsr - cr
        cr += adt if dv > adt else (-adt if dv < -adt else dv)
        st = cr * dt
        arrived = False
        if pyaw and ffr == 0.0 and ((e != 0.0 and e * st >= e * e)
                                    or (e * e < _EPS_C2 and cr * cr < _EPS_V2)):
            cpsi += e
            cr = 0.0
            arrived = True
        else:
            cpsi += st
        lr = self._lr
        lr0 = lr
        if lr != ffr:
            d1 = ffr - lr
            lr += adt if d1 > adt else (-adt if d1 < -adt else d1)
            self._lr = lr
        k = self._k_yaw
        psi = self._psi
        r = self._r
        racc = k * k * (cpsi + (2.0 / k) * lr - psi) - 2.0 * k * r + (lr - lr0) / dt
        r += racc * dt
        psi += r * dt
        if psi > 3.0 * math.pi or psi < -3.0 * math.pi:  # re-base the yaw states together
            sh = TWO_PI * round(psi / TWO_PI)
            psi -= sh
            cpsi -= sh
        if (cr == 0.0 and lr == 0.0 and fr == 0.0 and (not pyaw or arrived)
                and -_EPS < psi - cpsi < _EPS and -_EPS_V < r < _EPS_V):
            psi = cpsi
            r = racc = 0.0
            self._yaw_settled = True
            self._kyaw = kyaw
        else:
            self._yaw_settled = False
        self._cpsi = cpsi
        self._cr = cr
        self._psi = psi
        self._r = r
        ref = self.ref
        y = _rem(psi, TWO_PI)
        ref.yaw = PI if y == _NEG_PI else y
        ref.yaw_rate = r
        ref.yaw_acc = racc
