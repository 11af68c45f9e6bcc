"""Commander: arming, flight modes, failsafes -- a state machine without I/O (PX4's commander).

The GCS link calls the command methods (each returns ``(MAV_RESULT, reason)``) and reads the
state (``armed``, ``custom_mode``, ``landed_state``, ``system_status``, ``home``, events); the
daemon calls :meth:`Commander.update` once per control step and gives the returned
:class:`~fc.messages.Setpoint` to ``core.control(sp, commander.armed)``, and copies
``commander.gripper`` into ``ActuatorCommand.gripper`` (HIL channel 8).

Modes use PX4's custom_mode layout ``main << 16 | sub << 24``:
HOLD (4, 3), TAKEOFF (4, 2), LAND (4, 6), MISSION (4, 4), RTL (4, 5), OFFBOARD (6, 0).
Every time is simulated time (``now_us`` is the HIL clock).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

from fc import mission as M
from fc.envelope import Envelope
from fc.failsafe import COAST_AFTER_S, FRZ_MIN_ALT_M, AttitudeDR, BlindLanding, Failsafes, gyro_usable
from fc.messages import Setpoint, StateEstimate
from fc.navigator import GOTO, IDLE, LAND, TAKEOFF, MissionRunner, Navigator, wrap_pi

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6
# MAV_STATE
STATE_STANDBY, STATE_ACTIVE, STATE_CRITICAL = 3, 4, 5
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6

MODES = {  # name -> (main, sub)
    "HOLD": (MAIN_AUTO, SUB_LOITER),
    "TAKEOFF": (MAIN_AUTO, SUB_TAKEOFF),
    "LAND": (MAIN_AUTO, SUB_LAND),
    "MISSION": (MAIN_AUTO, SUB_MISSION),
    "RTL": (MAIN_AUTO, SUB_RTL),
    "OFFBOARD": (MAIN_OFFBOARD, 0),
}
MODE_BY_NUMBER = {v: k for k, v in MODES.items()}
_OFFBOARD_T, _TAKEOFF_T, _MISSION_T, _RTL_T = MODES["OFFBOARD"], MODES["TAKEOFF"], MODES["MISSION"], MODES["RTL"]
MODE_ALIASES = {"LOITER": "HOLD", "AUTO.LOITER": "HOLD", "AUTO.TAKEOFF": "TAKEOFF", "AUTO.LAND": "LAND",
                "AUTO.MISSION": "MISSION", "AUTO.RTL": "RTL", "AUTO": "MISSION"}
UNSUPPORTED_NAMES = {MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL", MAIN_ACRO: "ACRO",
                     MAIN_STABILIZED: "STABILIZED", 8: "RATTITUDE"}

FORCE_MAGIC = (21196.0, 2989.0)  # ARM_DISARM p2: MAVSDK / PX4 force, MAVProxy force
MAX_TILT_ARM_RAD = math.radians(30.0)
G = 9.8  # m/s^2 (Table I)
DENY_REPEAT_S = 0.5  # an identical refusal text is not repeated within this (simulated) time
DENY_TEXTS_PER_S = 20.0  # refusal texts said per second of wall time, at most (burst as many)


def custom_mode_of(main: int, sub: int) -> int:
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def mode_name(main: int, sub: int) -> str:
    return MODE_BY_NUMBER.get((main, sub), f"{main}/{sub}")


def parse_mode_name(name: str) -> tuple[int, int] | None:
    n = name.strip().upper()
    n = MODE_ALIASES.get(n, n)
    return MODES.get(n)


@dataclass(slots=True)
class Home:
    lat: float
    lon: float
    alt: float  # AMSL, m
    x: float  # local NED, m
    y: float
    z: float
    yaw: float


def _get(obj, *names, default=None):
    """First existing attribute (or mapping key) of ``obj`` among ``names``."""
    for n in names:
        if isinstance(obj, dict):
            if n in obj:
                return obj[n]
        elif hasattr(obj, n):
            return getattr(obj, n)
    return default


SENSORS = ("gyro", "accel", "mag", "baro", "gps")


def sensor_health(core) -> dict[str, bool | None]:
    """Per-sensor health from ``core.healthy`` (a dict or an object with boolean attributes gyro,
    accel, mag, baro, gps). Missing keys are None (unknown)."""
    h = _get(core, "healthy", "health", default=None)
    out: dict[str, bool | None] = {}
    for s in SENSORS:
        v = None
        if h is not None:
            v = _get(h, s, {"baro": "pressure"}.get(s, s), default=None)
            if callable(v):
                v = v()
        out[s] = None if v is None else bool(v)
    return out


def origin_of(core) -> M.LocalFrame | None:
    """The estimator's local origin as a LocalFrame, or None before the first GPS fix. From
    ``core.origin`` ((lat_deg, lon_deg, alt_m) or an object with lat/lon/alt) when the core has
    one, else ``core.estimator.origin_lat_deg / origin_lon_deg / origin_alt_m``."""
    o = _get(core, "origin", default=None)
    if o is None:
        est = _get(core, "estimator", default=None)
        if est is None:
            return None
        o = _get(est, "origin", default=None)
        if o is None:  # fc.estimation.Estimator: origin_lat_deg / origin_lon_deg / origin_alt_m (NaN until set)
            lat = _get(est, "origin_lat_deg", default=None)
            if lat is None:
                return None
            o = (lat, _get(est, "origin_lon_deg"), _get(est, "origin_alt_m"))
    if isinstance(o, M.LocalFrame):
        return o
    try:
        if isinstance(o, (tuple, list)):
            lat, lon, alt = float(o[0]), float(o[1]), float(o[2])
        else:
            lat = float(_get(o, "lat", "lat_deg", "lat0"))
            lon = float(_get(o, "lon", "lon_deg", "lon0"))
            alt = float(_get(o, "alt", "alt_m", "alt0"))
    except (TypeError, ValueError, IndexError):
        return None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        return None
    return M.LocalFrame(lat, lon, alt)


def _est_finite(e: StateEstimate) -> bool:
    """Attitude, position and velocity all finite. One sum instead of nine isfinite calls (every
    step): NaN or +-inf in any term makes ``v - v`` NaN; a finite sum past 1.8e308 (never a
    state estimate) would read as not finite, which is the safe side."""
    v = e.roll + e.pitch + e.yaw + e.x + e.y + e.z + e.vx + e.vy + e.vz
    return v - v == 0.0


class Commander:
    def __init__(self, store, core, mission: M.MissionStore | None = None):
        self.store = store
        self.core = core
        self.mission = mission if mission is not None else M.MissionStore()
        self.nav = Navigator(store)
        self.runner = MissionRunner(store, self.nav, self.mission)
        self.armed = False
        self.main_mode, self.sub_mode = MODES["HOLD"]
        self.custom_mode = custom_mode_of(self.main_mode, self.sub_mode)  # PX4 layout; kept with the mode
        self.in_air = False
        self.home: Home | None = None
        self.home_version = 0
        self.gripper = 0.0  # +1 release, -1 grab, 0 no command yet (HIL channel 8)
        self.events: deque[tuple[int, str]] = deque(maxlen=64)
        self.reached: deque[int] = deque(maxlen=64)  # MISSION_ITEM_REACHED to send
        self.changed = True  # heartbeat due now (arm / disarm / mode change)
        self.est = StateEstimate()
        self.now_us = 0
        self.critical = False
        self._last_us: int | None = None
        self._ground_since_us = 0
        self._flew = False
        self._rtl_phase = ""
        self._last_gcs_hb_us: int | None = None
        self._dl_lost = False
        self._takeoff_target = math.nan
        self._mission_done_told = False
        # robustness (docs/ROBUSTNESS.md): wall clock for the data link, envelope, failsafes
        self.clock = time.monotonic  # ground stations live in real time (injectable for tests)
        self._last_gcs_hb_wall: float | None = None
        self.env = Envelope(store)
        self.fs = Failsafes(store)
        self.refused = 0  # commands / setpoints refused for their values (SYS_STATUS errors_count2)
        self._said: dict[str, int] = {}  # rate limit of repeated refusal texts (key -> sim time us)
        self._deny_tokens = DENY_TEXTS_PER_S
        self._deny_wall = 0.0
        self.denials_unsaid = 0
        self._last_z = self._last_vz = 0.0  # of the last finite estimate (the blind landing starts there)
        self._last_att = (0.0, 0.0, 0.0, 0.0, 0.0)
        self._has_sample = hasattr(core, "sample")
        self._fs_n = 0
        self._fs_dt = 0.0

    # --- state views ----------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return mode_name(self.main_mode, self.sub_mode)

    def _is(self, name: str) -> bool:
        return (self.main_mode, self.sub_mode) == MODES[name]

    @property
    def landed_state(self) -> int:
        if not self.in_air:
            return LANDED_ON_GROUND
        b = self.nav.behaviour
        if b == LAND:
            return LANDED_LANDING
        if b == TAKEOFF:
            return LANDED_TAKEOFF
        return LANDED_IN_AIR

    @property
    def system_status(self) -> int:
        if self.critical or (self.armed and self.fs.active):
            return STATE_CRITICAL
        return STATE_ACTIVE if self.armed else STATE_STANDBY

    @property
    def frame(self) -> M.LocalFrame | None:
        return origin_of(self.core)

    def latest_estimate(self) -> StateEstimate:
        e = _get(self.core, "est", default=None)
        return e if isinstance(e, StateEstimate) else self.est

    def event(self, severity: int, text: str) -> None:
        self.events.append((severity, text))

    def _set_mode(self, name: str, announce: bool = True) -> None:
        m = MODES[name]
        if (self.main_mode, self.sub_mode) != m:
            self.main_mode, self.sub_mode = m
            self.custom_mode = custom_mode_of(*m)
            self.changed = True
            if announce:
                self.event(SEV_INFO, f"Mode: {name}")

    # --- pre-flight checks -------------------------------------------------------------------
    def preflight_check(self) -> tuple[bool, str]:
        """(armable, reason). Reads the latest estimate and sensor health from the core."""
        e = self.latest_estimate()
        if e is None or e.time_us == 0 and not (e.attitude_valid or e.alt_valid):
            return False, "no state estimate yet"
        if not _est_finite(e):
            return False, "state estimate is not finite"
        if not e.attitude_valid:
            return False, "attitude estimate not valid"
        if not e.alt_valid:
            return False, "altitude estimate not valid"
        need_pos = self.store.get("COM_ARM_WO_GPS") < 0.5
        if need_pos and not e.pos_valid:
            return False, "no position estimate (GPS)"
        if not e.converged:
            return False, "estimator not converged"
        for s, ok in sensor_health(self.core).items():
            if ok is False and (s != "gps" or need_pos):
                return False, f"{s} unhealthy"
        if need_pos and self.frame is None:
            return False, "no GPS origin yet"
        if abs(e.roll) > MAX_TILT_ARM_RAD or abs(e.pitch) > MAX_TILT_ARM_RAD:
            return False, "vehicle not level"
        if self._is("MISSION") and not self._mission_flyable():
            return False, "no valid mission"
        return True, ""

    @property
    def armable(self) -> bool:
        return not self.armed and self.preflight_check()[0]

    def _mission_flyable(self) -> bool:
        return any(it.is_nav for it in self.mission.items)

    def _deny(self, what: str, why: str) -> tuple[int, str]:
        text = f"{what} denied: {why}"
        # a flood of refused commands must not become a flood of STATUSTEXT to every ground
        # station: the same refusal is not said again within 0.5 s (simulated), and at most
        # DENY_TEXTS_PER_S refusals a second (wall) are said at all; the rest are counted and
        # summed up in one STATUSTEXT later
        wall = self.clock()
        tk = min(DENY_TEXTS_PER_S, self._deny_tokens + (wall - self._deny_wall) * DENY_TEXTS_PER_S)
        self._deny_wall = wall
        if tk < 1.0:
            self._deny_tokens = tk
            self.denials_unsaid += 1
            return DENIED, text
        self._deny_tokens = tk - 1.0
        if self.denials_unsaid:
            self.event(SEV_WARNING, f"{self.denials_unsaid} more refusals not shown (too many)")
            self.denials_unsaid = 0
        self._say_limited("deny:" + text, SEV_CRITICAL, text, DENY_REPEAT_S)
        return DENIED, text

    # --- commands (GCS link) --------------------------------------------------------------------
    def arm(self, now_us: int | None = None, force: bool = False) -> tuple[int, str]:
        if self.armed:
            return ACCEPTED, ""
        ok, why = self.preflight_check()
        if not ok and not force:
            return self._deny("Arming", why)
        e = self.latest_estimate()
        self.armed = True
        self.changed = True
        self.in_air = False
        self._flew = False
        self.fs.reset()
        self._set_override(math.nan)
        self._ground_since_us = self.now_us if now_us is None else now_us
        self._set_home(e)
        if self._is("LAND") or self._is("TAKEOFF") or self._is("RTL"):
            self._set_mode("HOLD", announce=False)
        self.nav.idle(e)
        self.event(SEV_INFO, "Armed" + (" (forced)" if force and not ok else "") + f" in {self.mode}")
        if self._is("MISSION"):
            self._start_mission(e, restart=False)
        return ACCEPTED, ""

    def disarm(self, now_us: int | None = None, force: bool = False, reason: str = "") -> tuple[int, str]:
        if not self.armed:
            return ACCEPTED, ""
        if self.in_air and not force:
            return self._deny("Disarming", "not landed (use force)")
        self._do_disarm(reason or ("by command" + (" (forced)" if force else "")))
        return ACCEPTED, ""

    def _do_disarm(self, reason: str) -> None:
        if self.fs.active:
            self.fs.safe(self.now_us, self.clock())
            self.fs.active = ""
        self.fs.blind = None
        self.fs.coasting = False
        self.fs.dr = None
        self._set_override(math.nan)
        if hasattr(self.core, "override_dr"):
            self.core.override_dr = None
        self.armed = False
        self.changed = True
        self.in_air = False
        self.runner.stop()
        self.nav.idle(self.est)
        self.event(SEV_INFO, f"Disarmed: {reason}")

    def set_mode(self, main: int, sub: int, now_us: int | None = None) -> tuple[int, str]:
        key = (int(main), int(sub))
        name = MODE_BY_NUMBER.get(key)
        if name is None and key[0] == MAIN_OFFBOARD:
            name = "OFFBOARD"
        if name is None:
            label = UNSUPPORTED_NAMES.get(key[0], f"{key[0]}/{key[1]}")
            return self._deny("Mode change", f"mode {label} not supported")
        return self.set_mode_name(name, now_us)

    def set_mode_name(self, name: str, now_us: int | None = None) -> tuple[int, str]:
        now = self.now_us if now_us is None else now_us
        e = self.latest_estimate()
        if self.fs.blind is not None:
            return self._deny("Mode change", "blind landing in progress (no sensor data)")
        if name == "HOLD":
            if self._is("HOLD"):
                return ACCEPTED, ""
            self.runner.stop()
            self._set_mode("HOLD")
            if self.armed and self.in_air:
                self.nav.hold(e, *self._stop_point(e))
            return ACCEPTED, ""
        if name == "TAKEOFF":
            return self.takeoff(math.nan, now)
        if name == "LAND":
            if self._is("LAND"):
                return ACCEPTED, ""
            return self.land(now, from_mode=True)
        if name == "MISSION":
            if not self._mission_flyable():
                return self._deny("Mission", "no valid mission uploaded")
            why = self.mission_outside()
            if why:
                return self._deny("Mission", why)
            if self._is("MISSION") and (self.runner.active or not self.armed):
                return ACCEPTED, ""
            self._set_mode("MISSION")
            if self.armed:
                self._start_mission(e, restart=False)
            return ACCEPTED, ""
        if name == "RTL":
            return self.rtl(now)
        if name == "OFFBOARD":
            if self._is("OFFBOARD"):
                return ACCEPTED, ""
            if not self._offboard_fresh(now):
                return self._deny("Offboard", "no setpoint in the last "
                                  f"{self.store.get('COM_OF_LOSS_T'):g} s")
            self.runner.stop()
            self._set_mode("OFFBOARD")
            self.nav.start_offboard(e)
            return ACCEPTED, ""
        return self._deny("Mode change", f"mode {name} not supported")

    def takeoff(self, alt_rel: float = math.nan, now_us: int | None = None) -> tuple[int, str]:
        if not self.armed:
            return self._deny("Takeoff", "disarmed")
        if self.fs.blind is not None:
            return self._deny("Takeoff", "blind landing in progress (no sensor data)")
        if math.isinf(alt_rel):
            return self.refuse("Takeoff", "altitude is infinite")
        if not math.isfinite(alt_rel):
            alt_rel = self.store.get("MIS_TAKEOFF_ALT")
        if not (0.1 <= alt_rel <= 100.0):
            return self.refuse("Takeoff", f"altitude {alt_rel:g} m out of range (0.1..100 m)")
        why = self.env.check_altitude(alt_rel)
        if why:
            return self._deny("Takeoff", why)
        if self.fs.no_climb:
            return self._deny("Takeoff", "low thrust margin: climbing refused")
        e = self.latest_estimate()
        home_z = self.home.z if self.home else e.z
        z_target = home_z - alt_rel
        if self._is("TAKEOFF") and self.nav.behaviour == TAKEOFF and abs(self._takeoff_target - z_target) < 1e-3:
            return ACCEPTED, ""  # a repeat
        if self.in_air and e.z <= z_target + self.store.get("NAV_MC_ALT_RAD"):
            # PX4: already at or above the take-off altitude -> just hold
            self.runner.stop()
            if not self._is("HOLD"):
                self._set_mode("HOLD")
                self.nav.hold(e)
            return ACCEPTED, ""
        self.runner.stop()
        self._set_mode("TAKEOFF", announce=False)
        self._takeoff_target = z_target
        self.nav.takeoff(e, z_target)
        self._lift_off()
        self.event(SEV_INFO, f"Takeoff to {alt_rel:.1f} m")
        return ACCEPTED, ""

    def land(self, now_us: int | None = None, from_mode: bool = False) -> tuple[int, str]:
        if not self.armed:
            if from_mode:  # selecting LAND while disarmed is harmless (PX4 allows it)
                self._set_mode("LAND")
                return ACCEPTED, ""
            return self._deny("Land", "disarmed")
        if self._is("LAND") or self.fs.blind is not None:
            return ACCEPTED, ""
        self.runner.stop()
        self._set_mode("LAND")
        if self.in_air:
            self.nav.land(self.latest_estimate())
        return ACCEPTED, ""

    def rtl(self, now_us: int | None = None) -> tuple[int, str]:
        if self.fs.blind is not None:
            return self._deny("RTL", "blind landing in progress (no sensor data)")
        if not self.armed or not self.in_air:
            return self._deny("RTL", "not flying")
        if self.home is None:
            return self._deny("RTL", "no home position")
        if self._is("RTL"):
            return ACCEPTED, ""
        self.runner.stop()
        self._set_mode("RTL")
        e = self.latest_estimate()
        z_rtl = min(e.z, self.home.z - self.store.get("RTL_RETURN_ALT"))
        if self.fs.no_climb:
            z_rtl = e.z  # low thrust margin: return at the current altitude
        self._rtl_phase = "climb"
        self.nav.goto(e, e.x, e.y, z_rtl)
        return ACCEPTED, ""

    def reposition(self, lat: float, lon: float, alt_amsl: float, yaw: float = math.nan,
                   speed: float = math.nan, now_us: int | None = None) -> tuple[int, str]:
        """DO_REPOSITION: fly to (lat, lon, alt AMSL) and hold there (mode HOLD). NaN (or lat=lon=0)
        keeps the current horizontal position, NaN alt the current altitude."""
        for n, v in (("latitude", lat), ("longitude", lon), ("altitude", alt_amsl), ("yaw", yaw), ("speed", speed)):
            if math.isinf(v):
                return self.refuse("Reposition", f"{n} is infinite")
        if math.isfinite(yaw) and abs(yaw) > 100.0:
            return self.refuse("Reposition", f"yaw {yaw:.3g} rad is not plausible")
        if not self.armed or not self.in_air:
            return self._deny("Reposition", "not flying")
        if self.fs.blind is not None:
            return self._deny("Reposition", "blind landing in progress (no sensor data)")
        frame = self.frame
        if frame is None:
            return self._deny("Reposition", "no global position")
        e = self.latest_estimate()
        x = y = math.nan
        if math.isfinite(lat) and math.isfinite(lon) and not (lat == 0.0 and lon == 0.0):
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return self.refuse("Reposition", "latitude/longitude out of range")
            x, y, _ = frame.to_local(lat, lon, frame.alt0)
        if math.isfinite(alt_amsl) and abs(alt_amsl - frame.alt0) > 1e5:
            return self.refuse("Reposition", f"altitude {alt_amsl:.3g} m is not plausible")
        z = frame.to_local(frame.lat0, frame.lon0, alt_amsl)[2] if math.isfinite(alt_amsl) else math.nan
        why = self.env.check_target(self._home_xyz(), x, y, z)
        if why:
            return self._deny("Reposition", why)
        if self.fs.no_climb and math.isfinite(z) and z < e.z - 0.1:
            return self._deny("Reposition", "low thrust margin: climbing refused")
        if math.isfinite(speed):
            speed, said = self.env.clamp_speed(speed)
            if said:
                self.event(SEV_WARNING, f"Reposition {said}")
        tx, ty, tz = self.nav.target
        same = (self._is("HOLD") and self.nav.behaviour == GOTO
                and all(abs(a - b) < 0.01 for a, b in ((x if math.isfinite(x) else tx, tx),
                                                       (y if math.isfinite(y) else ty, ty),
                                                       (z if math.isfinite(z) else tz, tz))))
        if same:
            return ACCEPTED, ""
        self.runner.stop()
        self._set_mode("HOLD")
        self.nav.goto(e, x, y, z, speed, yaw if math.isfinite(yaw) else math.nan)
        return ACCEPTED, ""

    def mission_start(self, first: float = math.nan, now_us: int | None = None) -> tuple[int, str]:
        """MISSION_START (300): from item ``first`` when given (pymavlink sends 0), else resume."""
        if not self._mission_flyable():
            return self._deny("Mission", "no valid mission uploaded")
        why = self.mission_outside()
        if why:
            return self._deny("Mission", why)
        e = self.latest_estimate()
        if self._is("MISSION") and self.runner.active:
            return ACCEPTED, ""  # already flying it: a repeat must not restart the mission
        if math.isfinite(first) and 0 <= int(first) < len(self.mission):
            self.mission.set_current(int(first))
            self.runner.finished = False
        self._set_mode("MISSION")
        if self.armed:
            self._start_mission(e, restart=False)
        return ACCEPTED, ""

    def set_mission_current(self, seq: int) -> bool:
        if not self.mission.set_current(seq):
            return False
        self.runner.finished = False
        if self._is("MISSION") and self.runner.active:
            self.runner.jump(seq, self.latest_estimate(), self.in_air)
        return True

    def mission_changed(self) -> None:
        """The link replaced or cleared the mission: stop flying the old one (PX4 does the same)."""
        self.runner.finished = False
        if self.runner.active:
            self.runner.stop()
            if self.armed and self.in_air:
                self._set_mode("HOLD")
                self.nav.hold(self.latest_estimate())
                self.event(SEV_WARNING, "Mission changed in flight: holding")

    def change_speed(self, speed: float) -> tuple[int, str]:
        """DO_CHANGE_SPEED as a command: horizontal speed of the current and later legs (m/s)."""
        if math.isinf(speed):
            return self.refuse("Change speed", "speed is infinite")
        if not (math.isfinite(speed) and speed > 0):
            return ACCEPTED, ""  # -1 / -2: no change
        speed, said = self.env.clamp_speed(speed)
        if said:
            self.event(SEV_WARNING, f"Change speed: {said}")
        self.runner.speed_xy = speed
        if self.nav.behaviour == GOTO:
            self.nav.set_speed(speed)
        return ACCEPTED, ""

    def set_gripper(self, action: int) -> tuple[int, str]:
        """DO_GRIPPER p2: 0 release, 1 grab."""
        if action not in (0, 1):
            return self.refuse("Gripper", f"action {action} (use 0 release, 1 grab)")
        self.gripper = 1.0 if action == 0 else -1.0
        self.event(SEV_INFO, "Gripper: " + ("release" if action == 0 else "grab"))
        return ACCEPTED, ""

    def offboard_setpoint(self, now_us: int, frame: int, type_mask: int, x: float, y: float, z: float,
                          vx: float, vy: float, vz: float, yaw: float, yaw_rate: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED. Frames 1 LOCAL_NED (absolute), 7 LOCAL_OFFSET_NED
        (offset, NED axes), 8 BODY_NED / 9 BODY_OFFSET_NED (offset from the current position, axes
        rotated by the current yaw, as MAVProxy's ``position`` sends). Returns False if ignored.

        Hostile values (docs/ROBUSTNESS.md): a field the type_mask uses that is NaN, infinite or
        not plausible refuses the whole setpoint (it does not refresh the offboard timer either, so
        a stream of bad setpoints ends in the offboard-loss HOLD); a sane target outside the flight
        envelope is clamped to it. Both are said in a STATUSTEXT (rate-limited) and counted."""
        if frame not in (1, 7, 8, 9):
            return False
        use_pos = [not (type_mask & b) for b in (1, 2, 4)]
        use_vel = [not (type_mask & b) for b in (8, 16, 32)]
        use_yaw = not (type_mask & 1024)
        use_rate = not (type_mask & 2048)
        if not (any(use_pos) or any(use_vel) or use_yaw or use_rate):
            return False
        env = self.env
        checks = [(n, v, lim, u) for n, v, used, lim, u in (
            ("x", x, use_pos[0], 1e5, "m"), ("y", y, use_pos[1], 1e5, "m"), ("z", z, use_pos[2], 1e5, "m"),
            ("vx", vx, use_vel[0], 1e3, "m/s"), ("vy", vy, use_vel[1], 1e3, "m/s"), ("vz", vz, use_vel[2], 1e3, "m/s"),
            ("yaw", yaw, use_yaw, 100.0, "rad"), ("yaw_rate", yaw_rate, use_rate, 100.0, "rad/s")) if used]
        for n, v, lim, u in checks:
            why = env.garbage(n, v, lim, u)
            if why:
                self.refused += 1
                self._say_limited("offboard-refused", SEV_WARNING, f"Offboard setpoint refused: {why}")
                return False
        e = self.latest_estimate()
        p = [x, y, z]
        v = [vx, vy, vz]
        if frame in (7, 8, 9):
            if frame == 7:
                c, s = 1.0, 0.0
            else:
                c, s = math.cos(e.yaw), math.sin(e.yaw)
            dx = x if use_pos[0] else 0.0
            dy = y if use_pos[1] else 0.0
            p = [e.x + c * dx - s * dy, e.y + s * dx + c * dy, e.z + (z if use_pos[2] else 0.0)]
            bvx = vx if use_vel[0] else 0.0
            bvy = vy if use_vel[1] else 0.0
            v = [c * bvx - s * bvy, s * bvx + c * bvy, vz]
            if use_yaw and frame in (8, 9):
                yaw = wrap_pi(e.yaw + yaw)
        nan = math.nan
        px = p[0] if use_pos[0] else nan
        py = p[1] if use_pos[1] else nan
        pz = p[2] if use_pos[2] else nan
        px, py, pz, said_p = env.clamp_position(self._home_xyz(), px, py, pz)
        qx = v[0] if use_vel[0] else nan
        qy = v[1] if use_vel[1] else nan
        qz = v[2] if use_vel[2] else nan
        qx, qy, qz, said_v = env.clamp_velocity(qx, qy, qz)
        if said_p or said_v:
            self._say_limited("offboard-clamped", SEV_WARNING,
                              "Offboard setpoint clamped: " + "; ".join(t for t in (said_p, said_v) if t))
        ob = self.nav.offboard
        ob.x, ob.y, ob.z = px, py, pz
        ob.vx, ob.vy, ob.vz = qx, qy, qz
        ob.yaw = wrap_pi(yaw) if use_yaw else nan
        ob.yaw_rate = yaw_rate if use_rate else nan
        ob.time_us = now_us
        return True

    def refuse(self, what: str, why: str) -> tuple[int, str]:
        """DENIED for a hostile value (counted for SYS_STATUS errors_count2), with its STATUSTEXT."""
        self.refused += 1
        return self._deny(what, why)

    def _say_limited(self, key: str, severity: int, text: str, every_s: float = 2.0) -> None:
        """A STATUSTEXT at most every ``every_s`` of simulated time per key (setpoint streams)."""
        last = self._said.get(key)
        if last is None or self.now_us - last >= every_s * 1e6 or self.now_us < last:
            if len(self._said) > 256:  # bounded: hostile input can make many distinct texts
                self._said.clear()
            self._said[key] = self.now_us
            self.event(severity, text)

    def _home_xyz(self) -> tuple[float, float, float]:
        h = self.home
        return (h.x, h.y, h.z) if h is not None else (0.0, 0.0, 0.0)

    def mission_outside(self) -> str:
        """'' if every navigation item of the mission is inside the flight envelope, else why not
        (needs the GPS origin; without it the check waits for the mission start)."""
        frame = self.frame
        if frame is None:
            return ""
        home_alt = self.home.alt if self.home and math.isfinite(self.home.alt) else frame.alt0
        for it in self.mission.items:
            if not it.is_nav or it.frame not in M.GLOBAL_FRAMES:
                continue
            why = self.item_outside(it, frame, home_alt)
            if why:
                return why
        return ""

    def item_outside(self, it: M.MissionItem, frame: M.LocalFrame, home_alt: float) -> str:
        """'' if one mission item's target is inside the envelope (relative to home), else why not."""
        if it.seq == 0 and M.is_home_placeholder(it, home_alt):
            return ""
        try:
            x, y, z = M.item_local_target(it, frame, home_alt)
        except (ValueError, OverflowError, ZeroDivisionError):
            return f"item {it.seq}: position not usable"
        if it.command == M.NAV_LAND:
            z = math.nan  # a landing ends on the ground, wherever its altitude says
        why = self.env.check_target(self._home_xyz(), x, y, z)
        return f"item {it.seq}: {why}" if why else ""

    def gcs_heartbeat(self, now_us: int) -> None:
        self._last_gcs_hb_us = now_us
        self._last_gcs_hb_wall = self.clock()
        if self._dl_lost:
            self._dl_lost = False
            self.fs.dll_land_at_us = None  # NAV_DLL_ACT 1: the link is back, keep holding
            self.event(SEV_INFO, "Data link regained")

    # --- helpers --------------------------------------------------------------------------------
    def _offboard_fresh(self, now_us: int) -> bool:
        t = self.nav.offboard.time_us
        return t >= 0 and (now_us - t) <= self.store.get("COM_OF_LOSS_T") * 1e6

    def _stop_point(self, e: StateEstimate) -> tuple[float, float, float]:
        """Where to hold when switching to HOLD: the current position (PX4 brakes, then holds)."""
        return e.x, e.y, e.z

    def _set_home(self, e: StateEstimate) -> None:
        frame = self.frame
        if frame is None:
            lat = lon = alt = math.nan
        else:
            lat, lon, alt = frame.to_global(e.x, e.y, e.z)
        self.home = Home(lat, lon, alt, e.x, e.y, e.z, e.yaw)
        self.home_version += 1

    def _lift_off(self) -> None:
        if not self.in_air:
            self.in_air = True
            self._flew = True
            self.changed = True

    def _start_mission(self, e: StateEstimate, restart: bool) -> None:
        frame = self.frame
        if frame is None:
            self.event(SEV_CRITICAL, "Mission denied: no global position")
            self._set_mode("HOLD")
            return
        home_alt = self.home.alt if self.home and math.isfinite(self.home.alt) else frame.alt0 - e.z
        home_z = self.home.z if self.home else e.z
        was_on_ground = not self.in_air
        self.runner.start(e, frame, home_alt, home_z, self.in_air, restart=restart)
        if was_on_ground and self.runner.active:
            self._lift_off()
        self.event(SEV_INFO, f"Mission started at item {self.mission.current}")
        self._collect_runner()

    def _collect_runner(self) -> None:
        r = self.runner
        while r.reached:
            self.reached.append(r.reached.pop(0))
        if r.gripper is not None:
            self.gripper = r.gripper
            self.event(SEV_INFO, "Gripper: " + ("release" if r.gripper > 0 else "grab"))
            r.gripper = None

    # --- the step -------------------------------------------------------------------------------
    PERIOD_US = 4000  # the commander and navigator run at 250 Hz of simulated time (at most)

    def update(self, now_us: int, est: StateEstimate) -> Setpoint:
        """Modes, failsafes and the navigator, once per PERIOD_US of simulated time: a sample that
        comes sooner (the 500 Hz loop: every other one) gets the last setpoint back at once. The
        controller and the estimator still run on every sample; PX4 runs its commander at 100 Hz
        and its navigator slower still. dt is the time since the last real update."""
        last = self._last_us
        if last is not None and 0 <= now_us - last < self.PERIOD_US:
            return self.nav.sp
        dt = 0.0 if last is None else max(0.0, min(0.1, (now_us - last) * 1e-6))
        self._last_us = now_us
        self.now_us = now_us
        self.est = est
        nav = self.nav

        finite = _est_finite(est)
        if not finite and not self.critical:
            self.critical = True
            self.changed = True
            self.event(SEV_CRITICAL, "State estimate not finite")
        elif finite and self.critical:
            self.critical = False
            self.changed = True

        # home follows the vehicle until arming (PX4 sets it at the first fix, then at arming)
        if not self.armed and est.pos_valid and finite and self.frame is not None:
            if self.home is None or not math.isfinite(self.home.lat):
                self._set_home(est)

        if finite:
            self._last_z = est.z
            self._last_vz = est.vz
            self._last_att = (est.roll, est.pitch, est.p, est.q, est.r)

        mt = (self.main_mode, self.sub_mode)  # the mode at the start of the step (_is(), inlined)
        if mt == _OFFBOARD_T and not self._offboard_fresh(now_us):
            self._set_mode("HOLD", announce=False)
            self.event(SEV_WARNING, "Offboard setpoints lost: HOLD")
            if self.armed and self.in_air:
                nav.hold(est, *self._stop_point(est))
                rec = self.fs.note("offboard_lost", now_us, self.clock(), "HOLD")
                rec["safe_t_us"], rec["safe_wall"] = now_us, rec["wall"]
            else:
                nav.idle(est)

        if not self.armed:
            nav.idle(est)
            return nav.update(dt, est)

        # a blind landing, once started, flies to its end (docs/ROBUSTNESS.md)
        if self.fs.blind is not None:
            return self._blind_step(dt, self._blind_sample_level())
        if self.fs.coasting:  # samples are back after a short --realtime gap: normal control again
            self.fs.coasting = False
            self.fs.dr = None
            self._set_override(math.nan)
        if self.in_air:
            why = "estimate_nonfinite" if not finite else ""
            if not why and self._has_sample:
                fs = self.fs
                h = self.home
                up = (h.z if h is not None else 0.0) - est.z > FRZ_MIN_ALT_M and nav.ground_time == 0.0
                if fs.dr is not None:  # in a bad run: dead-reckon the attitude on the torques flown
                    fs.dr.step(*self._achieved_torque(), dt)
                why = fs.imu_step(self.core.sample, dt, up)
                if fs.imu_bad_s == 0.0 and fs.frozen_s == 0.0:
                    if fs.dr is not None:
                        fs.dr = None
                elif fs.dr is None:  # a bad run begins: the estimate is still the last good one,
                    # propagated one step on held (or repeated) data
                    fs.good = (est.roll, est.pitch, est.p, est.q, est.r)
                    fs.dr = self._new_dr()
            if why:
                self._start_blind(why)
                return self._blind_step(0.0, self._blind_sample_level())

        if not finite:
            # on the ground: nothing sensible to fly, keep the last setpoint (motors idle)
            return nav.sp

        self._failsafes(now_us, est, dt)

        # on the ground: idle unless something asks to fly
        if not self.in_air:
            if self._is("OFFBOARD"):
                ob = nav.offboard
                wants_up = ((math.isfinite(ob.z) and ob.z < est.z - 0.15)
                            or (math.isfinite(ob.vz) and ob.vz < -0.1))
                if wants_up:
                    self._lift_off()
                    nav.start_offboard(est)
            if not self.in_air:
                if nav.behaviour != IDLE:
                    nav.idle(est)
                sp = nav.update(dt, est)
                self._auto_disarm(now_us)
                return sp

        sp = nav.update(dt, est, self._thrust_ratio())
        landed_now = nav.on_ground_detected
        if self.fs.no_climb and not sp.idle:  # low thrust margin: never ask to go up
            if sp.z == sp.z and sp.z < est.z:
                sp.z = est.z
            if sp.vz == sp.vz and sp.vz < 0.0:
                sp.vz = 0.0

        # mode-specific progress
        mt = (self.main_mode, self.sub_mode)
        if mt == _TAKEOFF_T:
            if nav.behaviour == TAKEOFF and nav.reached:
                self._set_mode("HOLD", announce=False)
                self.event(SEV_INFO, "Takeoff complete: HOLD")
                nav.hold(est, *nav.target)
        elif mt == _MISSION_T:
            self.runner.update(dt, est, self.in_air, landed_now)
            self._collect_runner()
            if self.runner.finished and not self.runner.active and not self._mission_done_told:
                self._mission_done_told = True
                self.event(SEV_INFO, "Mission finished")
            if self.runner.active:
                self._mission_done_told = False
        elif mt == _RTL_T:
            self._rtl_step(est)

        if landed_now and self.in_air:
            self.in_air = False
            self._ground_since_us = now_us
            self.changed = True
            self.event(SEV_INFO, "Landing detected")
            nav.idle(est)
            sp = nav.update(0.0, est)
        # freeze mass adaptation during a landing descent and while ground contact is being
        # confirmed: the ground reaction would otherwise be learnt as a lighter vehicle (PX4
        # freezes its hover-thrust estimator likewise); the mass learnt in flight is kept
        self.core.airborne = not ((self.in_air and nav.ground_time > 0.0) or nav.behaviour == LAND)  # maybe_landed
        self._auto_disarm(now_us)
        return sp

    def _thrust_ratio(self) -> float:
        """The controller's last collective thrust over the hover thrust of its own mass estimate
        (core.wrench.thrust / (core.mass_hat g); the airframe's nominal mass when there is
        no estimate), NaN when the core does not say. PX4's land detector likewise compares with
        its hover-thrust estimate: with a payload on board the nominal hover thrust is the wrong
        yardstick (0.636 kg against 0.486 kg kept a softly tuned ASMC above the threshold on the
        ground)."""
        core = self.core
        try:
            m = core.mass_hat
            if not 0.0 < m < math.inf:
                m = core.vehicle.mass
            return float(core.wrench.thrust) / (float(m) * G)
        except (AttributeError, TypeError, ValueError, ZeroDivisionError):
            return math.nan

    @property
    def maybe_landed(self) -> bool:
        """Ground contact is being confirmed (PX4's maybe_landed): a hint for the controller to
        freeze adaptation."""
        return self.in_air and self.nav.ground_time > 0.0

    def _rtl_step(self, est: StateEstimate) -> None:
        nav = self.nav
        h = self.home
        if self._rtl_phase == "climb" and nav.reached:
            self._rtl_phase = "return"
            nav.goto(est, h.x, h.y, nav.target[2])
        elif self._rtl_phase == "return" and nav.reached:
            self._rtl_phase = "land"
            nav.land(est, h.x, h.y)

    def _failsafes(self, now_us: int, est: StateEstimate, dt: float) -> None:
        """The failsafes that land or hold (fc/failsafe.py); only in the air."""
        if not self.in_air:
            return
        fs = self.fs
        # data-link loss, on the WALL clock (ground stations live in real time)
        if self._last_gcs_hb_wall is not None and not self._dl_lost \
                and (act := int(round(self.store.get("NAV_DLL_ACT")))):
            wall = self.clock()
            if wall - self._last_gcs_hb_wall > self.store.get("COM_DL_LOSS_T"):
                self._dl_lost = True
                if act == 1:
                    self.event(SEV_CRITICAL, "Data link lost: HOLD, then LAND in "
                               f"{self.store.get('COM_DLL_LAND_T'):g} s")
                    rec = fs.note("data_link_lost", now_us, wall, "HOLD then LAND")
                    fs.active = fs.active or "data_link_lost"
                    self.runner.stop()
                    self._set_mode("HOLD")
                    self.nav.hold(est, *self._stop_point(est))
                    fs.dll_land_at_us = now_us + int(self.store.get("COM_DLL_LAND_T") * 1e6)
                elif act == 2:
                    self.event(SEV_CRITICAL, "Data link lost: RTL")
                    fs.note("data_link_lost", now_us, wall, "RTL")
                    fs.active = fs.active or "data_link_lost"
                    if self.rtl()[0] != ACCEPTED:
                        self.land()
                else:
                    self.event(SEV_CRITICAL, "Data link lost: LAND")
                    fs.note("data_link_lost", now_us, wall, "LAND")
                    fs.active = fs.active or "data_link_lost"
                    self.land()
        if fs.dll_land_at_us is not None and now_us >= fs.dll_land_at_us:
            fs.dll_land_at_us = None
            if self._dl_lost:
                self.event(SEV_CRITICAL, "Data link still lost: LAND")
                self.land()
        # the estimator / controller detectors watch slow things (>= 0.5 s): every 5th step
        self._fs_dt += dt
        self._fs_n += 1
        if self._fs_n >= 5:
            why = fs.estimator_step(self.core, est, self._fs_dt)
            self._fs_n = 0
            self._fs_dt = 0.0
            if why:
                self._failsafe_land(why)

    FAILSAFE_TEXT = {
        "altitude_lost": "Altitude estimate lost (no baro)",
        "position_lost": "Position estimate lost (no GPS)",
        "estimator_diverged": "Estimator diverged (altitude observer)",
        "mass_pinned": "Mass estimate at its bound",
        "thrust_margin": "Low thrust margin (motors saturated): no climb",
        "sensor_lost": "Sensor data lost",
        "sensor_bad": "Sensor data unusable",
        "sensor_frozen": "Sensor data frozen",
        "estimate_nonfinite": "State estimate not finite",
    }

    def _failsafe_land(self, name: str) -> None:
        fs = self.fs
        if name == "thrust_margin":
            fs.no_climb = True
        landing = self._is("LAND") or (self._is("RTL") and self._rtl_phase == "land")
        if not any(r["name"] == name and r["safe_t_us"] is None for r in fs.history):
            fs.note(name, self.now_us, self.clock(), "LAND")
        fs.active = fs.active or name
        if not landing:
            self.event(SEV_CRITICAL, f"{self.FAILSAFE_TEXT.get(name, name)}: LAND")
            self.land()

    def _achieved_torque(self) -> tuple[float, float, float]:
        m = getattr(getattr(self.core, "chain", None), "mixer", None)
        if m is None:
            return 0.0, 0.0, 0.0
        a = m.achieved
        return a.tx, a.ty, a.tz

    def _new_dr(self):
        """Attitude dead reckoning from the last good sample's estimate; the rotors' torque state is
        the estimator's lagged wrench (what they produce, not the last command: the controller's
        commands switch from step to step, the rotors low-pass them)."""
        v = _get(self.core, "vehicle", default=None)
        if v is None or not hasattr(v, "Ixx"):
            return None
        est = _get(self.core, "estimator", default=None)
        torque = getattr(est, "torque_lagged", None) or self._achieved_torque()
        return AttitudeDR(v, *self.fs.good, torque=torque)

    def _hover_thrust(self) -> float:
        m = _get(self.core, "mass_hat", default=math.nan)
        if not (isinstance(m, float) and math.isfinite(m) and m > 0):
            v = _get(self.core, "vehicle", default=None)
            m = float(getattr(v, "mass", 0.486))
        return m * G

    def _set_override(self, thrust_n: float) -> None:
        if hasattr(self.core, "override_thrust"):
            self.core.override_thrust = thrust_n

    def _start_blind(self, name: str) -> None:
        """No usable sensor data in the air: the open-loop landing of fc/failsafe.py."""
        fs = self.fs
        z, vz = self._last_z, self._last_vz
        home_z = self.home.z if self.home is not None else 0.0
        fs.blind = BlindLanding(home_z - z, vz, self.store.get("MPC_LAND_SPEED"))
        fs.active = name
        if name == "estimate_nonfinite":
            fs.good = self._last_att  # the last finite estimate's attitude
            fs.dr = None
        fs.note(name, self.now_us, self.clock(), "blind landing")
        self.runner.stop()
        self._set_mode("LAND", announce=False)
        self.changed = True
        self.core.airborne = False  # no adaptation on what is left
        if fs.dr is None:
            fs.dr = self._new_dr()
        if hasattr(self.core, "override_dr"):
            self.core.override_dr = fs.dr
        self.event(SEV_CRITICAL, f"{self.FAILSAFE_TEXT.get(name, name)}: blind landing, motors off in "
                   f"{fs.blind.duration_s:.1f} s")

    def _blind_sample_level(self) -> bool:
        """Attitude hold during the blind landing: only on a gyro that still works (the accel was
        the bad one) and a finite attitude estimate; never on a frozen or lost stream."""
        if self.fs.active not in ("sensor_bad",):
            return False
        s = _get(self.core, "sample", default=None)
        e = self.est
        return (s is not None and gyro_usable(s)
                and all(math.isfinite(v) for v in (e.roll, e.pitch, e.p, e.q, e.r)))

    def _blind_step(self, dt: float, level: bool = False) -> Setpoint:
        b = self.fs.blind
        b.t += dt
        if hasattr(self.core, "override_level"):
            self.core.override_level = level
            self.core.override_dt = dt
        if b.done:
            self._do_disarm("blind landing complete, motors stopped")
            self.nav.idle(self.est)
            return self.nav.sp
        self._set_override(b.ratio() * self._hover_thrust())
        return self.nav.sp

    def sensor_gap(self, gap_s: float, dt: float) -> bool:
        """``--realtime``: a timer tick without a new sample, ``gap_s`` seconds after the last one.
        Returns True when the host must run ``core.control`` and send the motors now (a blind
        landing is flying, or has just stopped the motors)."""
        fs = self.fs
        if not self.armed:
            return False
        if fs.blind is None:
            if not self.in_air or gap_s < COAST_AFTER_S:
                return False
            if not fs.coasting:  # a short gap: level the dead-reckoned attitude, hover thrust
                fs.coasting = True
                e = self.est
                fs.good = (e.roll, e.pitch, e.p, e.q, e.r)  # the last sample's estimate
                fs.dr = self._new_dr()
                if fs.dr is not None:  # the simulator held the last command meanwhile
                    n = max(1, int(gap_s / 0.002))
                    for _ in range(n):
                        fs.dr.step(*self._achieved_torque(), gap_s / n)
                if hasattr(self.core, "override_dr"):
                    self.core.override_dr = fs.dr
                    self.core.override_level = False
            if gap_s < self.store.get("COM_SNS_LOSS_T"):
                if hasattr(self.core, "override_dt"):
                    self.core.override_dt = dt
                self._set_override(self._hover_thrust())
                return True
            fs.coasting = False
            self._start_blind("sensor_lost")
        self._blind_step(dt)
        return True

    def _auto_disarm(self, now_us: int) -> None:
        if not self.armed or self.in_air:
            return
        limit = self.store.get("COM_DISARM_LAND") if self._flew else self.store.get("COM_DISARM_PRFLT")
        if limit > 0 and (now_us - self._ground_since_us) > limit * 1e6:
            self._do_disarm("landed" if self._flew else "no takeoff after arming")
