"""The mission runner: flies a :class:`fc.mission.MissionStore` through the navigator, item by item,
with PX4's semantics (src/modules/navigator/mission*.cpp) for the items QGroundControl offers a
PX4 multicopter:

| item | flown as |
|---|---|
| NAV_TAKEOFF 22 | climb at the current position to its altitude (done at once if already there) |
| NAV_WAYPOINT 16, NAV_LOITER_TO_ALT 31 | a straight leg; p1 hold time (s), p2 acceptance radius, p4 yaw (deg) |
| NAV_LOITER_TIME 19 | a leg, then hover p1 s |
| NAV_LOITER_UNLIM 17 | a leg, then hover until the mission is changed or the mode leaves MISSION |
| NAV_LAND 21 | to its position (0, 0: here), then land; the mission ends on touchdown |
| NAV_RETURN_TO_LAUNCH 20 | the commander's RTL takes over (mode RTL), the mission is done |
| NAV_DELAY 93 | hover p1 s (PX4 reads only p1) |
| CONDITION_YAW 115 | turn to p1 deg (p4 1: relative, p3 -1 counter-clockwise / 1 clockwise) at p2 deg/s, hovering |
| DO_JUMP 177 | back to item p1, p2 times (-1: always); the counters restart with the mission |
| DO_CHANGE_SPEED 178 | p1 0 / 1 horizontal, 2 climb, 3 descent speed = p2 m/s (-1: unchanged, -2: default) |
| DO_SET_HOME 179 | home here (p1 1) or at p5..p7 |
| DO_LAND_START 189 | a marker (MAV_CMD_DO_LAND_START jumps to it) |
| DO_GRIPPER 211 | p2 0 release, 1 grab (HIL channel 8) |
| camera, mount, ROI, servo | accepted, announced once, ignored (no payload here) |

PX4 does not accept CONDITION_YAW in missions; QGC offers it, so it is flown here. DO items run at
once, in order, when the runner reaches them. Reports through attributes the commander reads after
each step: ``reached`` (seq list, for MISSION_ITEM_REACHED), ``gripper`` (+1 / -1 / None),
``requests`` (actions only the commander can take: ``("rtl",)``, ``("set_home", lat, lon, alt)`` /
``("set_home",)`` for here, ``("say", severity, text)``), ``finished``.
"""
from __future__ import annotations

import math

from fc import mission as M
from fc.geometry import LocalFrame, wrap_pi
from fc.messages import StateEstimate
from fc.modes import SEV_NOTICE
from fc.navigator import IDLE, LAND, Navigator, finite

NAN = math.nan
YAW_DEFAULT_RATE_DEG_S = 30.0  # CONDITION_YAW with p2 = 0


class MissionRunner:
    def __init__(self, store, nav: Navigator, mission: M.MissionStore):
        self.store = store
        self.nav = nav
        self.mission = mission
        self.active = False
        self.finished = False
        self.reached: list[int] = []
        self.gripper: float | None = None
        self.requests: list[tuple] = []
        self.error: str | None = None
        self.speed_xy = NAN
        self.speed_up = NAN  # DO_CHANGE_SPEED p1 2 / 3: vertical speeds of the legs, m/s
        self.speed_down = NAN
        self.frame: LocalFrame | None = None
        self.home_alt = 0.0
        self.home_z = 0.0
        self._phase = ""
        self._hold_left = 0.0
        self._seq = -1
        self._jumps: dict[int, int] = {}  # DO_JUMP seq -> jumps done
        self._announced: set[int] = set()  # payload items said once per mission start
        self._yaw_from = self._yaw_to = self._yaw_rate = 0.0

    @property
    def taking_off(self) -> bool:
        return self.active and self._phase == "takeoff"

    @property
    def landing(self) -> bool:
        return self.active and self._phase == "land"

    def start(self, est: StateEstimate, frame: LocalFrame, home_alt_amsl: float, home_z: float,
              in_air: bool, restart: bool = False) -> None:
        self.frame = frame
        self.home_alt = home_alt_amsl
        self.home_z = home_z
        self.active = True
        self.error = None
        self.reached = []
        if restart or self.finished:
            self.mission.current = 0
            self._jumps.clear()
            self._announced.clear()
        self.finished = False
        self.speed_xy = self.speed_up = self.speed_down = NAN
        self._seq = -1
        self._begin(self.mission.current, est, in_air)

    def stop(self) -> None:
        self.active = False

    def jump(self, seq: int, est: StateEstimate, in_air: bool) -> None:
        if self.active:
            self.finished = False
            self._begin(seq, est, in_air)

    def land_start_index(self) -> int:
        """The first DO_LAND_START item, -1 if there is none."""
        return next((it.seq for it in self.mission.items if it.command == M.DO_LAND_START), -1)

    # -- items ------------------------------------------------------------------------------------
    def _begin(self, seq: int, est: StateEstimate, in_air: bool) -> None:
        """Start item ``seq`` (executing DO items at once), or finish."""
        items = self.mission.items
        while True:
            if seq >= len(items):
                self._finish(est)
                return
            it = items[seq]
            self.mission.current = seq
            self._seq = seq
            if seq == 0 and M.is_home_placeholder(it, self.home_alt):
                seq += 1
                continue
            nxt = self._do_item(it)
            if nxt is None:
                break
            if nxt < 0:  # the item ended the mission (RTL)
                return
            seq = nxt
        if not in_air and it.command != M.NAV_TAKEOFF:
            # PX4: a mission started on the ground takes off (MIS_TAKEOFF_ALT) before its first item
            alt = self.store.get("MIS_TAKEOFF_ALT")
            if it.is_nav:
                z = M.item_local_target(it, self.frame, self.home_alt)[2]
                z_to = min(self.home_z - alt, z) if it.command != M.NAV_LAND else self.home_z - alt
            else:
                z_to = self.home_z - alt
            self._phase = "implicit_takeoff"
            self.nav.takeoff(est, z_to)
            return
        self._start_item(it, est)

    def _do_item(self, it: M.MissionItem) -> int | None:
        """Run an immediate item; the next seq, -1 when the mission ends here, None for an item
        that flies (navigation, delay, yaw)."""
        c = it.command
        seq = it.seq
        if c == M.DO_CHANGE_SPEED:
            kind, v = int(it.param1) if math.isfinite(it.param1) else 1, it.param2
            new = v if v > 0 else (NAN if v == -2 else None)  # -1 (or 0): unchanged; -2: the default
            if new is not None:
                if kind in (0, 1):
                    self.speed_xy = new
                    if self.nav.behaviour == "GOTO":
                        self.nav.set_speed(new if new == new else self.store.get("MPC_XY_CRUISE"))
                elif kind == 2:
                    self.speed_up = new
                elif kind == 3:
                    self.speed_down = new
        elif c == M.DO_GRIPPER:
            self.gripper = 1.0 if int(it.param2) == 0 else -1.0
        elif c == M.DO_JUMP:
            target, repeat = int(it.param1), int(it.param2)
            done = self._jumps.get(seq, 0)
            if repeat < 0 or done < repeat:
                self._jumps[seq] = done + 1
                self.reached.append(seq)
                return target
        elif c == M.DO_SET_HOME:
            if math.isfinite(it.param1) and it.param1 >= 0.5:
                self.requests.append(("set_home",))
            else:
                alt = it.z + self.home_alt if it.frame in M.RELATIVE_FRAMES else it.z
                self.requests.append(("set_home", it.lat, it.lon, alt))
        elif c == M.DO_LAND_START:
            pass  # a marker
        elif c == M.NAV_RETURN_TO_LAUNCH:
            self.reached.append(seq)
            self.requests.append(("rtl",))
            self._end()
            return -1
        elif c in M.PAYLOAD_COMMANDS and c not in M.NAV_COMMANDS:
            if seq not in self._announced:
                self._announced.add(seq)
                self.requests.append(("say", SEV_NOTICE, f"Mission item {seq}: {M.COMMAND_NAMES[c]} ignored "
                                      "(no camera, mount or servo on this vehicle)"))
        else:
            return None
        if c != M.DO_JUMP:
            self.reached.append(seq)
        return seq + 1

    def _start_item(self, it: M.MissionItem, est: StateEstimate) -> None:
        c = it.command
        nav = self.nav
        if c == M.NAV_DELAY:
            self._phase = "delay"
            self._hold_left = max(0.0, it.param1)
            nav.hold(est, *self._hold_point(est))
            return
        if c == M.CONDITION_YAW:
            self._phase = "yaw"
            yaw0 = nav.yaw_setpoint(est)
            ang = math.radians(it.param1)
            if it.param4 >= 0.5:  # relative: p3 the direction
                ang = yaw0 + (-abs(ang) if it.param3 < 0 else abs(ang))
            self._yaw_from, self._yaw_to = yaw0, wrap_pi(ang) if it.param4 < 0.5 else ang
            if it.param4 < 0.5:  # absolute: the short way (p3 0), or the given direction
                d = wrap_pi(self._yaw_to - yaw0)
                if it.param3 > 0 and d < 0:
                    d += 2.0 * math.pi
                elif it.param3 < 0 and d > 0:
                    d -= 2.0 * math.pi
                self._yaw_to = yaw0 + d
            rate = it.param2 if math.isfinite(it.param2) and it.param2 > 0 else YAW_DEFAULT_RATE_DEG_S
            self._yaw_rate = math.radians(rate)
            self._hold_left = 0.0
            x, y, z = self._hold_point(est)
            nav.hold(est, x, y, z, yaw0)
            return
        x, y, z = M.item_local_target(it, self.frame, self.home_alt)
        self._start_nav_item(it, x, y, z, est)

    def _start_nav_item(self, it: M.MissionItem, x: float, y: float, z: float, est: StateEstimate) -> None:
        nav = self.nav
        if it.command == M.NAV_TAKEOFF:
            self._phase = "takeoff"
            if est.z <= z + self.store.get("NAV_MC_ALT_RAD"):
                # already at or above the take-off altitude: the item is done
                nav.hold(est)
                self._phase = "done"
            else:
                nav.takeoff(est, z)
        elif it.command == M.NAV_LAND:
            if math.isfinite(x) and math.isfinite(y) and math.hypot(x - est.x, y - est.y) > self.store.get("NAV_ACC_RAD"):
                self._phase = "land_approach"
                nav.goto(est, x, y, NAN, self.speed_xy)
            else:
                self._phase = "land"
                nav.land(est, x, y)
        else:  # WAYPOINT, LOITER_TO_ALT, LOITER_TIME, LOITER_UNLIM
            self._phase = "goto"
            acc = it.param2 if it.command == M.NAV_WAYPOINT else NAN
            yaw = math.radians(it.param4) if math.isfinite(it.param4) else NAN
            if it.command == M.NAV_LOITER_UNLIM:
                self._hold_left = math.inf
            else:
                self._hold_left = it.param1 if math.isfinite(it.param1) and it.param1 > 0 else 0.0
            nav.goto(est, x, y, z, self.speed_xy, yaw, acc, vz_max=self._vz_max(z, est))

    def _vz_max(self, z: float, est: StateEstimate) -> float:
        v = self.speed_down if z > est.z else self.speed_up
        return v if v == v else NAN

    def _end(self) -> None:
        self.finished = True
        self.active = False
        self._phase = ""
        if self.mission.items:
            self.mission.current = len(self.mission.items) - 1

    def _finish(self, est: StateEstimate) -> None:
        self._end()
        if self.nav.behaviour not in (LAND, IDLE):
            self.nav.hold(est, *self._hold_point(est))

    def _hold_point(self, est: StateEstimate) -> tuple:
        sp = self.nav.sp
        if finite(sp.x, sp.y, sp.z):
            return sp.x, sp.y, sp.z
        return est.x, est.y, est.z

    def update(self, dt: float, est: StateEstimate, in_air: bool, landed: bool) -> None:
        """Advance after the navigator's step. ``landed``: touchdown was detected this step."""
        if not self.active:
            return
        nav = self.nav
        items = self.mission.items
        if self._seq < 0 or self._seq >= len(items):
            self._finish(est)
            return
        it = items[self._seq]
        ph = self._phase
        if ph == "implicit_takeoff":
            if nav.reached:
                self._start_item(it, est)
        elif ph == "takeoff":
            if nav.reached:
                self._done(est)
        elif ph == "done":
            self._done(est)
        elif ph == "goto":
            if nav.reached:
                if self._hold_left > 0:
                    self._phase = "loiter"
                    if self._hold_left == math.inf:
                        self.reached.append(self._seq)  # LOITER_UNLIM: reached, then stays
                    nav.hold(est, *nav.target)
                else:
                    self._done(est)
        elif ph in ("loiter", "delay"):
            self._hold_left -= dt
            if self._hold_left <= 0:
                self._done(est)
        elif ph == "yaw":
            self._hold_left += dt
            span = self._yaw_to - self._yaw_from
            k = min(1.0, self._yaw_rate * self._hold_left / abs(span)) if abs(span) > 1e-9 else 1.0
            nav.set_yaw(wrap_pi(self._yaw_from + k * span))
            if k >= 1.0 and abs(wrap_pi(est.yaw - self._yaw_to)) < math.radians(self.store.get("MIS_YAW_ERR")):
                self._done(est)
        elif ph == "land_approach":
            if nav.reached:
                self._phase = "land"
                nav.land(est, *nav.target[:2])
        elif ph == "land":
            if landed:
                self.reached.append(self._seq)
                self._end()  # PX4 ends the mission on landing; items after a LAND are not flown

    def _done(self, est: StateEstimate) -> None:
        self.reached.append(self._seq)
        self._begin(self._seq + 1, est, True)
