"""Return to launch, as PX4's RTL (src/modules/navigator/rtl_direct.cpp, RTL_TYPE 0):

    CLIMB    to the return altitude, at the position where RTL began (accepted on altitude alone)
    RETURN   straight to the destination at that altitude (NAV_ACC_RAD / NAV_MC_ALT_RAD)
    DESCEND  to RTL_DESCEND_ALT above the destination, over it (accepted on altitude)
    LOITER   RTL_LAND_DELAY s (< 0: hover there until told otherwise)
    LAND     at the destination (the land detector ends it; the commander disarms)

The return altitude is ``max(current, destination + RTL_RETURN_ALT)`` (the current altitude when the
thrust margin forbids climbing); the destination is the closest of home and the rally points
(chosen by the commander). Every phase change is said in a STATUSTEXT (PX4's texts). Positions
local NED, m; the navigator flies each leg.
"""
from __future__ import annotations

from fc.messages import StateEstimate

IDLE, CLIMB, RETURN, DESCEND, LOITER, LAND = "", "climb", "return", "descend", "loiter", "land"


class ReturnToLaunch:
    def __init__(self, store, nav):
        self.store = store
        self.nav = nav
        self.phase = IDLE
        self.dest = (0.0, 0.0, 0.0)
        self.z_return = 0.0
        self.z_descend = 0.0
        self._loiter_s = 0.0

    @property
    def landing(self) -> bool:
        return self.phase == LAND

    def start(self, est: StateEstimate, dest: tuple[float, float, float], climb: bool = True,
              stop: tuple[float, float, float] | None = None) -> str:
        """Begin at the current state; ``stop``: where the vehicle comes to rest braking (local
        NED, m; default where it is), the point the climb and the return leg start from, so that
        a vehicle moving away is not pulled back to where RTL was commanded. Returns the
        STATUSTEXT that announces it."""
        get = self.store.get
        dx, dy, dz = dest
        self.dest = dest
        self.z_return = min(est.z, dz - get("RTL_RETURN_ALT")) if climb else est.z
        self.z_descend = max(self.z_return, dz - get("RTL_DESCEND_ALT"))
        nav = self.nav
        sx, sy = (stop[0], stop[1]) if stop is not None else (est.x, est.y)
        if est.z - self.z_return > get("NAV_MC_ALT_RAD"):
            self.phase = CLIMB
            nav.goto(est, sx, sy, self.z_return)
        else:
            self._start_return(est, (sx, sy, est.z))
        return (f"RTL: start return at {dz - self.z_return:.0f} m ({dz - self.z_return:.1f} m above "
                f"destination)")

    def _start_return(self, est: StateEstimate, start: tuple[float, float, float] | None = None) -> None:
        self.phase = RETURN
        self.nav.goto(est, self.dest[0], self.dest[1], self.z_return, start=start)

    def stop(self) -> None:
        self.phase = IDLE

    def update(self, dt: float, est: StateEstimate) -> str:
        """Advance after the navigator's step; returns a STATUSTEXT to say, or ''."""
        nav = self.nav
        get = self.store.get
        ph = self.phase
        if ph == CLIMB:
            if abs(est.z - self.z_return) < get("NAV_MC_ALT_RAD"):
                self._start_return(est)
        elif ph == RETURN:
            if nav.reached:
                self.phase = DESCEND
                nav.goto(est, self.dest[0], self.dest[1], self.z_descend)
        elif ph == DESCEND:
            if abs(est.z - self.z_descend) < get("NAV_MC_ALT_RAD"):
                delay = get("RTL_LAND_DELAY")
                if delay == 0.0:
                    return self._land(est)
                self.phase = LOITER
                self._loiter_s = delay
                nav.hold(est, self.dest[0], self.dest[1], self.z_descend)
                if delay < 0:
                    return "RTL: completed, loitering"
        elif ph == LOITER:
            if self._loiter_s >= 0.0:
                self._loiter_s -= dt
                if self._loiter_s <= 0.0:
                    return self._land(est)
        return ""

    def _land(self, est: StateEstimate) -> str:
        self.phase = LAND
        self.nav.land(est, self.dest[0], self.dest[1])
        return "RTL: land at destination"
