"""The flight envelope: what a target may ask of the vehicle (PX4's geofence limits and speed limits).

Two kinds of answer, always stated in a STATUSTEXT by the caller:

* **refused** -- a value that is not a number (NaN where a number is needed, +-Inf) or not plausible
  (a position beyond PLAUSIBLE_POS_M, a speed beyond PLAUSIBLE_VEL_MS, a yaw beyond PLAUSIBLE_YAW_RAD):
  garbage, never flown, never "fixed up";
* **outside the envelope** -- a sane number beyond a limit: commands and mission items are refused
  (DENIED / MISSION_ACK with a reason: the ground station knows at once); streamed offboard
  setpoints, which have no acknowledgement, are **clamped** to the limit and the clamping is said.

Limits (parameters): GF_MAX_HOR_DIST (horizontal distance from home), GF_MAX_VER_DIST (altitude
above home), both 0 = off; BELOW_HOME_M below home at most (setpoints deeper into the ground
only push the vehicle into it); MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN for speeds (the
reference generator enforces them too); MPC_TILTMAX_AIR is enforced by the position loop on every
step (no target can ask for more tilt).

All positions local NED metres (the estimator's frame), relative to ``home`` = (x, y, z) of home
(or the origin when there is no home yet).
"""
from __future__ import annotations

import math

PLAUSIBLE_POS_M = 1.0e5  # |x|, |y|, |z| beyond this is garbage, not a far target
PLAUSIBLE_VEL_MS = 1.0e3
PLAUSIBLE_YAW_RAD = 100.0
BELOW_HOME_M = 2.0  # targets at most this far below home (NED z <= home.z + BELOW_HOME_M)
CLAMP_MARGIN_M = 0.3  # an offboard setpoint beyond a limit is held this far inside it (hovering at
# the limit itself would breach it at every noise crossing: a geofence warning each time)

_isfinite = math.isfinite


def _fmt(v: float) -> str:
    return f"{v:.3g}"


class Envelope:
    def __init__(self, store):
        self.store = store

    # -- limits ---------------------------------------------------------------------------------
    @property
    def max_hor(self) -> float:
        v = self.store.get("GF_MAX_HOR_DIST")
        return v if v > 0 else math.inf

    @property
    def max_ver(self) -> float:
        v = self.store.get("GF_MAX_VER_DIST")
        return v if v > 0 else math.inf

    def _get(self, name: str, default: float) -> float:
        return self.store.get(name) if name in self.store else default

    @property
    def max_vxy(self) -> float:
        return self._get("MPC_XY_VEL_MAX", 5.0)

    @property
    def max_vup(self) -> float:
        return self._get("MPC_Z_VEL_MAX_UP", 3.0)

    @property
    def max_vdn(self) -> float:
        return self._get("MPC_Z_VEL_MAX_DN", 1.5)

    # -- plausibility ---------------------------------------------------------------------------
    @staticmethod
    def garbage(name: str, v: float, limit: float, unit: str) -> str:
        """'' if v is a plausible finite number (|v| <= limit), else why not."""
        if v != v:
            return f"{name} is NaN"
        if not _isfinite(v):
            return f"{name} is infinite"
        if abs(v) > limit:
            return f"{name} {_fmt(v)} {unit} is not plausible"
        return ""

    # -- commands and mission items: refuse ------------------------------------------------------
    def check_target(self, home: tuple[float, float, float], x: float, y: float, z: float) -> str:
        """'' if the position target (NaN = that axis unchanged) is inside the envelope, else why."""
        for n, v in (("x", x), ("y", y), ("z", z)):
            if v == v:
                why = self.garbage(n, v, PLAUSIBLE_POS_M, "m")
                if why:
                    return why
        hx, hy, hz = home
        if x == x and y == y:
            d = math.hypot(x - hx, y - hy)
            if d > self.max_hor:
                return (f"{_fmt(d)} m from home is beyond GF_MAX_HOR_DIST "
                        f"{_fmt(self.max_hor)} m")
        if z == z:
            alt = hz - z
            if alt > self.max_ver:
                return f"altitude {_fmt(alt)} m above home is beyond GF_MAX_VER_DIST {_fmt(self.max_ver)} m"
            if alt < -BELOW_HOME_M:
                return f"altitude {_fmt(alt)} m is more than {BELOW_HOME_M:g} m below home"
        return ""

    def check_altitude(self, alt_above_home: float) -> str:
        if alt_above_home > self.max_ver:
            return (f"altitude {_fmt(alt_above_home)} m above home is beyond GF_MAX_VER_DIST "
                    f"{_fmt(self.max_ver)} m")
        return ""

    def clamp_speed(self, v: float) -> tuple[float, str]:
        """A horizontal speed (DO_CHANGE_SPEED, reposition) limited to MPC_XY_VEL_MAX."""
        lim = self.max_vxy
        if v > lim:
            return lim, f"speed {_fmt(v)} m/s clamped to MPC_XY_VEL_MAX {_fmt(lim)} m/s"
        return v, ""

    # -- offboard setpoints: clamp ---------------------------------------------------------------
    def clamp_position(self, home: tuple[float, float, float], x: float, y: float, z: float
                       ) -> tuple[float, float, float, str]:
        """(x, y, z) pulled back inside the envelope (NaN axes untouched), and what was done."""
        hx, hy, hz = home
        what = []
        if x == x and y == y:
            dx, dy = x - hx, y - hy
            d = math.hypot(dx, dy)
            lim = self.max_hor
            if d > lim:
                k = max(0.0, lim - min(CLAMP_MARGIN_M, 0.5 * lim)) / d
                x, y = hx + dx * k, hy + dy * k
                what.append(f"{_fmt(d)} m from home to GF_MAX_HOR_DIST {_fmt(lim)} m")
        if z == z:
            alt = hz - z
            if alt > self.max_ver:
                z = hz - (self.max_ver - min(CLAMP_MARGIN_M, 0.5 * self.max_ver))
                what.append(f"altitude {_fmt(alt)} m to GF_MAX_VER_DIST {_fmt(self.max_ver)} m")
            elif alt < -BELOW_HOME_M:
                z = hz + BELOW_HOME_M
                what.append(f"altitude {_fmt(alt)} m to {-BELOW_HOME_M:g} m")
        return x, y, z, "; ".join(what)

    def clamp_velocity(self, vx: float, vy: float, vz: float) -> tuple[float, float, float, str]:
        what = []
        if vx == vx and vy == vy:
            h = math.hypot(vx, vy)
            lim = self.max_vxy
            if h > lim:
                vx, vy = vx * lim / h, vy * lim / h
                what.append(f"speed {_fmt(h)} m/s to MPC_XY_VEL_MAX {_fmt(lim)} m/s")
        elif vx == vx or vy == vy:
            lim = self.max_vxy
            if vx == vx and abs(vx) > lim:
                what.append(f"vx {_fmt(vx)} m/s to {_fmt(lim)} m/s")
                vx = math.copysign(lim, vx)
            if vy == vy and abs(vy) > lim:
                what.append(f"vy {_fmt(vy)} m/s to {_fmt(lim)} m/s")
                vy = math.copysign(lim, vy)
        if vz == vz:
            if -vz > self.max_vup:
                what.append(f"climb {_fmt(-vz)} m/s to MPC_Z_VEL_MAX_UP {_fmt(self.max_vup)} m/s")
                vz = -self.max_vup
            elif vz > self.max_vdn:
                what.append(f"descent {_fmt(vz)} m/s to MPC_Z_VEL_MAX_DN {_fmt(self.max_vdn)} m/s")
                vz = self.max_vdn
        return vx, vy, vz, "; ".join(what)
