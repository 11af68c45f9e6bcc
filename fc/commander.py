"""Commander: arming, flight modes, failsafes -- a state machine without I/O (PX4's commander).

Doors (typed, nothing else crosses them):

* in, from the core (:class:`VehicleCore`): ``est`` (StateEstimate), ``sample`` (SensorSample),
  ``controller_status()`` (ControllerStatus), ``estimator_status()`` (EstimatorStatus), ``vehicle``;
* out, to the core: :attr:`Commander.control_mode` (ControlMode: armed, mass adaptation on/off,
  the blind landing's open-loop thrust and attitude hold) and the Setpoint :meth:`update` returns;
  ``gripper`` goes to HIL channel 8;
* the ground-station link calls the public command methods (each returns ``(MAV_RESULT,
  reason)``), reads :meth:`vehicle_status` and takes what the commander has to say from its
  outbox (``events``, ``reached``, ``changed``).

The host (fc.stack.FlightStack) calls :meth:`Commander.update` once per control step.

Modes use PX4's custom_mode layout ``main << 16 | sub << 24``:
HOLD (4, 3), TAKEOFF (4, 2), LAND (4, 6), MISSION (4, 4), RTL (4, 5), OFFBOARD (6, 0).
Every time is simulated time (``now_us`` is the HIL clock).
"""
from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from fc import manual as MAN
from fc import mission as M
from fc.airframe import Vehicle
from fc.envelope import Envelope
from fc.failsafe import COAST_AFTER_S, FRZ_MIN_ALT_M, AttitudeDR, BlindLanding, Failsafes, gyro_usable, imu_usable
from fc.geofence import FENCE_CHECK_S, GF_HOLD, GF_LAND, GF_NONE, GF_RETURN, GF_TERMINATE, Geofence, rally_points
from fc.geometry import G, LocalFrame, euler_from_quat, wrap_pi
from fc.messages import (
    ATT_ANGLE,
    ATT_RATE,
    ControllerStatus,
    ControlMode,
    EstimatorStatus,
    Home,
    SensorSample,
    Setpoint,
    StateEstimate,
)
from fc.mission_runner import MissionRunner
from fc.modes import (  # noqa: F401
    ACCEPTED,
    DENIED,
    FAILED,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    MANUAL_MODES,
    MODE_ALIASES,
    MODE_BY_NUMBER,
    MODES,
    SEV_CRITICAL,
    SEV_ERROR,
    SEV_INFO,
    SEV_NOTICE,
    SEV_WARNING,
    STATE_ACTIVE,
    STATE_CRITICAL,
    STATE_STANDBY,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_RTL,
    SUB_TAKEOFF,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    UNSUPPORTED_NAMES,
    custom_mode_of,
    mode_name,
    parse_mode_name,
)
from fc.navigator import ALTCTL_KIND, CONTACT_T_THR, GOTO, IDLE, LAND, POSCTL_KIND, TAKEOFF, Navigator
from fc.ratelimit import TokenBucket
from fc.rtl import ReturnToLaunch

_OFFBOARD_T, _TAKEOFF_T, _MISSION_T, _RTL_T = MODES["OFFBOARD"], MODES["TAKEOFF"], MODES["MISSION"], MODES["RTL"]
_POSCTL_T, _ALTCTL_T = MODES["POSCTL"], MODES["ALTCTL"]
_MANUAL_TS = frozenset(MODES[n] for n in MANUAL_MODES)  # (main, sub) of the manual modes

# MAV_FRAME of offboard setpoints (SET_POSITION_TARGET_LOCAL_NED.coordinate_frame)
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9
OFFBOARD_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
# SET_POSITION_TARGET_GLOBAL_INT frames: AMSL (0, 5), relative to home (3, 6); terrain (10, 11) needs a
# terrain estimate (PX4: a distance sensor), which this vehicle has not
FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_TERRAIN = 0, 3, 10
FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT, FRAME_GLOBAL_TERRAIN_INT = 5, 6, 11
# POSITION_TARGET_TYPEMASK bits: a set bit means "ignore this field"
TM_X, TM_Y, TM_Z, TM_VX, TM_VY, TM_VZ = 1, 2, 4, 8, 16, 32
TM_AX, TM_AY, TM_AZ, TM_FORCE = 64, 128, 256, 512
TM_YAW, TM_YAW_RATE = 1024, 2048
TM_KNOWN = 4095  # bits 0-11; anything above is unknown
# ATTITUDE_TARGET_TYPEMASK bits (a set bit ignores the field; THRUST_BODY_SET selects thrust_body)
AT_ROLL_RATE, AT_PITCH_RATE, AT_YAW_RATE, AT_THRUST_BODY, AT_THROTTLE, AT_ATTITUDE = 1, 2, 4, 32, 64, 128
AT_KNOWN = 1 | 2 | 4 | 32 | 64 | 128
ATT_TILT_MAX_RAD = math.radians(60.0)  # attitude targets beyond this tilt are clamped (the altitude law's
# tilt compensation saturates there, and the Euler-angle SMC is not meant for more)
QUAT_NORM_TOL = 0.1  # a SET_ATTITUDE_TARGET quaternion of norm outside 1 +- this is refused (else normalised)
FORCE_MAGIC = (21196.0, 2989.0)  # ARM_DISARM p2: MAVSDK / PX4 force, MAVProxy force
MAX_TILT_ARM_RAD = math.radians(30.0)
DENY_REPEAT_S = 0.5  # an identical refusal text is not repeated within this (simulated) time
DENY_TEXTS_PER_S = 20.0  # refusal texts said per second of wall time, at most (burst as many)
SENSORS = ("gyro", "accel", "mag", "baro", "gps")


class VehicleCore(Protocol):
    """What the commander reads from the core (fc.core.FlightCore; tests use a kinematic stand-in)."""

    vehicle: Vehicle  # the airframe the fc believes
    est: StateEstimate  # the latest estimate
    sample: SensorSample  # the sample it came from

    def controller_status(self) -> ControllerStatus: ...

    def thrust_and_hover_n(self) -> tuple[float, float]: ...  # (thrust flown, hover thrust), N

    def estimator_status(self) -> EstimatorStatus: ...


@dataclass(slots=True)
class VehicleStatus:
    """Commander -> ground-station link (PX4's vehicle_status, home_position, vehicle_land_detected
    and mission_result in one): a snapshot, refreshed by :meth:`Commander.vehicle_status`."""

    armed: bool = False
    main_mode: int = MAIN_AUTO
    sub_mode: int = SUB_LOITER
    custom_mode: int = 0  # PX4 layout
    system_status: int = STATE_STANDBY  # MAV_STATE
    landed_state: int = LANDED_ON_GROUND  # MAV_LANDED_STATE
    in_air: bool = False
    home: Home | None = None
    frame: LocalFrame | None = None  # the estimator's local origin (None before a GPS fix)
    mission_count: int = 0
    mission_current: int = 0
    mission_state: int = 0  # MISSION_STATE_* of MISSION_CURRENT
    in_mission_mode: bool = False
    refused: int = 0  # commands / setpoints / parameters refused for their values


# MISSION_STATE (MAVLink MISSION_CURRENT.mission_state)
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE, MISSION_STATE_PAUSED, \
    MISSION_STATE_COMPLETE = 1, 2, 3, 4, 5


def _est_finite(e: StateEstimate) -> bool:
    """Attitude, position and velocity all finite. One sum instead of nine isfinite calls (every
    step): NaN or +-inf in any term makes ``v - v`` NaN; a finite sum past 1.8e308 (never a
    state estimate) would read as not finite, which is the safe side."""
    v = e.roll + e.pitch + e.yaw + e.x + e.y + e.z + e.vx + e.vy + e.vz
    return v - v == 0.0


FENCE_CLEAR_US = 1_000_000  # a breach is over after this long back inside (us of simulated time)


def braking_stop(e: StateEstimate, acc_m_s2: float, jerk_m_s3: float) -> tuple[float, float, float]:
    """Where the reference chain (fc/control/refgen.py) brings a vehicle moving at ``e``'s
    horizontal velocity v to rest when told to stop: its carrot, v 2/wn ahead of a vehicle at
    steady speed (the smoothing filter's lag, wn = e J / (2 a)), brakes at a over v^2 / (2 a).
    Local NED, m, along the velocity; the altitude kept. (PX4: Navigator::calculate_breaking_stop,
    from MPC_ACC_HOR and MPC_JERK_AUTO.)"""
    vx, vy = e.vx, e.vy
    v = math.hypot(vx, vy)
    if not (v > 1e-3 and acc_m_s2 > 0.0 and jerk_m_s3 > 0.0 and math.isfinite(v)):
        return e.x, e.y, e.z
    wn = math.e * jerk_m_s3 / (2.0 * acc_m_s2)
    k = v / (2.0 * acc_m_s2) + 2.0 / wn  # d / v, s
    return e.x + vx * k, e.y + vy * k, e.z


def clamp_tilt(roll: float, pitch: float, tilt_max: float) -> tuple[float, float, bool]:
    """(roll, pitch) with the tilt ``acos(cos roll cos pitch)`` at most ``tilt_max`` (rad), the tilt
    direction kept (the horizontal thrust direction of ZYX Euler angles: ``(-tan pitch, tan roll /
    cos pitch)``); True if clamped."""
    c = math.cos(roll) * math.cos(pitch)
    if c >= math.cos(tilt_max):
        return roll, pitch, False
    # the thrust's horizontal direction in the heading frame (-sin pitch cos roll, sin roll): defined
    # for any angles, also beyond 90 degrees of tilt
    dx, dy = -math.sin(pitch) * math.cos(roll), math.sin(roll)
    n = math.hypot(dx, dy)
    k = math.tan(tilt_max) / n if n > 0.0 else 0.0
    ax, ay = dx * k, dy * k  # horizontal thrust per vertical thrust at the limit
    p = math.atan(-ax)
    return math.atan(ay * math.cos(p)), p, True


class Commander:
    def __init__(self, store, core: VehicleCore, mission: M.MissionStore | None = None):
        self.store = store
        self.core = core
        self.vehicle = core.vehicle
        self.control_mode = ControlMode()  # out: to core.control, with the Setpoint of update()
        self.mission = mission if mission is not None else M.MissionStore()
        self.fence = M.MissionStore(M.TYPE_FENCE)
        self.rally = M.MissionStore(M.TYPE_RALLY)
        self.geofence = Geofence(self.fence)
        self.nav = Navigator(store)
        self.runner = MissionRunner(store, self.nav, self.mission)
        self.return_ = ReturnToLaunch(store, self.nav)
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
        self._takeoff_rel = math.nan  # m above home of a take-off asked for while disarmed
        self._fence_due_us = 0
        self._breach = ""  # the geofence breach being handled ('' inside)
        self._safe_stop: tuple[float, float, float] | None = None  # the last stop point inside the fence
        self._inside_since_us: int | None = None  # back inside after a breach since (simulated us)
        self._last_gcs_hb_us: int | None = None
        self._dl_lost = False
        self._takeoff_target = math.nan
        self._mission_done_told = False
        # robustness (docs/ROBUSTNESS.md): wall clock for the data link, envelope, failsafes
        self.clock = time.monotonic  # ground stations live in real time (injectable for tests)
        self._last_gcs_hb_wall: float | None = None
        self.env = Envelope(store)
        self.fs = Failsafes(store)
        self.battery = None  # fc.battery.BatteryStatus, set by the host (FlightStack): low-battery failsafe
        self.refused = 0  # commands / setpoints refused for their values (SYS_STATUS errors_count2)
        self._said: dict[str, int] = {}  # rate limit of repeated refusal texts (key -> sim time us)
        self._deny_bucket = TokenBucket(DENY_TEXTS_PER_S, DENY_TEXTS_PER_S)  # wall clock
        self.denials_unsaid = 0
        self._last_z = self._last_vz = 0.0  # of the last finite estimate (the blind landing starts there)
        self._last_att = (0.0, 0.0, 0.0, 0.0, 0.0)
        # the inertial estimate is not trusted after IMU data was unusable (a blind landing, or
        # COM_SNS_BAD_T of bad data on the ground): when the data is usable again on a disarmed
        # vehicle the estimator re-aligns at rest before arming (docs/ROBUSTNESS.md)
        self._imu_realign = False
        self.on_realign: Callable[[str], None] | None = None  # the host's re-alignment (FlightStack)
        self._frame: LocalFrame | None = None
        self._vs = VehicleStatus()
        self._fs_n = 0
        self._fs_dt = 0.0
        self._rc_lost = False  # the manual-control loss failsafe has acted (until sticks return)

    # --- state views ----------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.control_mode.armed

    @armed.setter
    def armed(self, v: bool) -> None:
        self.control_mode.armed = v

    @property
    def mode(self) -> str:
        return mode_name(self.main_mode, self.sub_mode)

    def is_mode(self, name: str) -> bool:
        """The current mode is ``name`` (a key of fc.modes.MODES)."""
        return (self.main_mode, self.sub_mode) == MODES[name]

    _is = is_mode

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
    def frame(self) -> LocalFrame | None:
        """The estimator's local origin as a LocalFrame; None before the first GPS fix."""
        o = self.core.estimator_status().origin
        if o is None:
            return None
        f = self._frame
        if f is None or (f.lat0, f.lon0, f.alt0) != o:  # the origin is refined now and then
            f = self._frame = LocalFrame(*o)
        return f

    def latest_estimate(self) -> StateEstimate:
        return self.core.est

    def sensor_health(self) -> dict[str, bool]:
        """Per-sensor health (gyro, accel, mag, baro, gps) from the estimator."""
        return self.core.estimator_status().health()

    def vehicle_status(self) -> VehicleStatus:
        """The state the ground-station link reports, refreshed now (one reused object)."""
        v = self._vs
        v.armed = self.armed
        v.main_mode, v.sub_mode, v.custom_mode = self.main_mode, self.sub_mode, self.custom_mode
        v.system_status = self.system_status
        v.landed_state = self.landed_state
        v.in_air = self.in_air
        v.home = self.home
        v.frame = self.frame
        mis = self.mission
        n = len(mis)
        v.mission_count = n
        v.mission_current = mis.current if n else 0
        r = self.runner
        if n == 0:
            v.mission_state = MISSION_STATE_NO_MISSION
        elif r.finished:
            v.mission_state = MISSION_STATE_COMPLETE
        elif r.active:
            v.mission_state = MISSION_STATE_ACTIVE
        elif mis.current > 0:
            v.mission_state = MISSION_STATE_PAUSED
        else:
            v.mission_state = MISSION_STATE_NOT_STARTED
        v.in_mission_mode = self.is_mode("MISSION")
        v.refused = self.refused
        return v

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
        if self._imu_realign:
            return False, "IMU data unusable (the estimator re-aligns when it is back)"
        if not e.converged:
            return False, "estimator not converged"
        for s, ok in self.sensor_health().items():
            if not ok and (s != "gps" or need_pos):
                return False, f"{s} unhealthy"
        if need_pos and self.frame is None:
            return False, "no GPS origin yet"
        if abs(e.roll) > MAX_TILT_ARM_RAD or abs(e.pitch) > MAX_TILT_ARM_RAD:
            return False, "vehicle not level"
        if self._is("MISSION") and not self._mission_flyable():
            return False, "no valid mission"
        if self.mode in MANUAL_MODES:
            why = self._manual_unusable()
            if why:
                return False, why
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
        if not self._deny_bucket.take(self.clock()):
            self.denials_unsaid += 1
            return DENIED, text
        if self.denials_unsaid:
            self.event(SEV_WARNING, f"{self.denials_unsaid} more refusals not shown (too many)")
            self.denials_unsaid = 0
        self._say_limited("deny:" + text, SEV_CRITICAL, text, DENY_REPEAT_S)
        return DENIED, text

    deny = _deny  # public: the link refuses a command for a reason only it knows (same texts, same limits)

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
        self._breach = ""
        takeoff = self._is("TAKEOFF")
        if self._is("LAND") or takeoff or self._is("RTL"):
            self._set_mode("HOLD", announce=False)
        self.nav.idle(e)
        self.event(SEV_INFO, "Armed" + (" (forced)" if force and not ok else "") + f" in {self.mode}")
        if takeoff:  # PX4: NAV_TAKEOFF (or TAKEOFF mode) while disarmed climbs once armed
            rel = self._takeoff_rel if math.isfinite(self._takeoff_rel) else self.store.get("MIS_TAKEOFF_ALT")
            self._takeoff_rel = math.nan
            self._climb(rel, e)
        if self._is("MISSION"):
            if self.runner.finished:  # arming alone does not fly a finished mission again
                self.event(SEV_NOTICE, "Mission already flown: MISSION_START or selecting MISSION again "
                           "flies it from the start")
            else:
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
        self.control_mode.blind_dr = None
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
        if name in MANUAL_MODES:
            if self.mode == name:
                return ACCEPTED, ""
            if self.armed:  # PX4: a manual mode needs sticks to fly (selectable disarmed, SPEC)
                why = self._manual_unusable()
                if why:
                    return self._deny("Mode change", f"{name}: {why}")
            self.runner.stop()
            self._set_mode(name)
            self._rc_lost = False
            if self.armed and self.in_air:
                self.nav.start_manual(e, POSCTL_KIND if name == "POSCTL" else ALTCTL_KIND)
            return ACCEPTED, ""
        return self._deny("Mode change", f"mode {name} not supported")

    def takeoff(self, alt_amsl: float = math.nan, now_us: int | None = None) -> tuple[int, str]:
        """NAV_TAKEOFF, as PX4: ``alt_amsl`` (p7) is the altitude AMSL, m; NaN, or lower than home +
        MIS_TAKEOFF_ALT, takes home + MIS_TAKEOFF_ALT (with a STATUSTEXT). Accepted while disarmed:
        the mode becomes TAKEOFF and the climb starts when armed (QGroundControl arms after the
        ACK). Already at or above the altitude in the air: HOLD there."""
        if self.fs.blind is not None:
            return self._deny("Takeoff", "blind landing in progress (no sensor data)")
        if math.isinf(alt_amsl):
            return self.refuse("Takeoff", "altitude is infinite")
        e = self.latest_estimate()
        min_rel = self.store.get("MIS_TAKEOFF_ALT")
        if math.isfinite(alt_amsl):
            home_alt = self._home_alt_amsl()
            if home_alt is None:
                return self._deny("Takeoff", "no home position for an altitude AMSL (send NaN for MIS_TAKEOFF_ALT)")
            rel = alt_amsl - home_alt
            if not -1e4 < rel < 1e4:
                return self.refuse("Takeoff", f"altitude {alt_amsl:.6g} m AMSL is not plausible "
                                   f"(home is at {home_alt:.1f} m AMSL)")
            if rel < min_rel - 0.1:
                self._say_limited("takeoff-min", SEV_CRITICAL, f"Using minimum takeoff altitude: {min_rel:.2f} m",
                                  DENY_REPEAT_S)
                rel = min_rel
            rel = max(rel, min_rel)
        else:
            rel = min_rel
            self._say_limited("takeoff-min", SEV_INFO, f"Using minimum takeoff altitude: {min_rel:.2f} m",
                              DENY_REPEAT_S)
        why = self.env.check_altitude(rel)
        if why:
            return self._deny("Takeoff", why)
        if self.fs.no_climb:
            return self._deny("Takeoff", "low thrust margin: climbing refused")
        if not self.armed:
            if self._is("TAKEOFF") and self._takeoff_rel == rel:
                return ACCEPTED, ""  # a repeat
            self.runner.stop()
            self._takeoff_rel = rel
            self._set_mode("TAKEOFF", announce=False)
            self.event(SEV_INFO, f"Takeoff to {rel:.1f} m when armed")
            return ACCEPTED, ""
        return self._climb(rel, e)

    def _climb(self, rel: float, e: StateEstimate) -> tuple[int, str]:
        """Take off (armed) to ``rel`` m above home."""
        home_z = self.home.z if self.home else e.z
        z_target = home_z - rel
        if self._is("TAKEOFF") and self.nav.behaviour == TAKEOFF and abs(self._takeoff_target - z_target) < 1e-3:
            return ACCEPTED, ""  # a repeat
        if self.in_air and e.z <= z_target + self.store.get("NAV_MC_ALT_RAD"):
            # PX4: already at or above the take-off altitude -> just hold
            self.runner.stop()
            self.event(SEV_WARNING, "Already higher than takeoff altitude")
            if not self._is("HOLD"):
                self._set_mode("HOLD")
                self.nav.hold(e)
            return ACCEPTED, ""
        self.runner.stop()
        self._set_mode("TAKEOFF", announce=False)
        self._takeoff_target = z_target
        self.nav.takeoff(e, z_target)
        self._lift_off()
        self.event(SEV_INFO, f"Takeoff to {rel:.1f} m")
        return ACCEPTED, ""

    def _home_alt_amsl(self) -> float | None:
        """Home AMSL, m: the home position's, else (disarmed, before the first fix's home) the
        estimator's ground altitude; None without a GPS origin."""
        h = self.home
        if h is not None and math.isfinite(h.alt):
            return h.alt
        f = self.frame
        return f.alt0 if f is not None else None

    def land(self, now_us: int | None = None, from_mode: bool = False,
             stop: tuple[float, float, float] | None = None) -> tuple[int, str]:
        """LAND (at ``stop``, local NED m, default the braking stop point :meth:`_stop_point`)."""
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
            e = self.latest_estimate()
            sx, sy, _sz = stop or self._stop_point(e)  # (PX4's Land: at the braking stop point)
            self.nav.land(e, sx, sy)
        return ACCEPTED, ""

    def rtl(self, now_us: int | None = None, stop: tuple[float, float, float] | None = None) -> tuple[int, str]:
        """Return to the closest of home and the rally points (PX4's RTL_TYPE 0: fc/rtl.py),
        starting from ``stop`` (local NED m, default the braking stop point :meth:`_stop_point`)."""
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
        dest = self._rtl_destination(e)
        self.event(SEV_INFO, self.return_.start(e, dest, climb=not self.fs.no_climb,
                                            stop=stop or self._stop_point(e)))
        return ACCEPTED, ""

    def _rtl_destination(self, e: StateEstimate) -> tuple[float, float, float]:
        """Home, or a rally point closer than home (2-D from here, by more than NAV_ACC_RAD)."""
        h = self.home
        best, best_d = (h.x, h.y, h.z), math.hypot(e.x - h.x, e.y - h.y)
        margin = self.store.get("NAV_ACC_RAD")
        home_alt = h.alt if math.isfinite(h.alt) else (self.frame.alt0 if self.frame else 0.0)
        for p in rally_points(self.rally, self.frame, home_alt):
            d = math.hypot(e.x - p[0], e.y - p[1])
            if d + margin < best_d:
                best, best_d = p, d
        return best

    def reposition(self, lat: float, lon: float, alt_amsl: float, yaw: float = math.nan,
                   speed: float = math.nan, now_us: int | None = None, change_mode: bool = True
                   ) -> tuple[int, str]:
        """DO_REPOSITION: fly to (lat, lon, alt AMSL) and hold there (mode HOLD). NaN (or lat=lon=0)
        keeps the current horizontal position, NaN alt the current altitude. Without
        ``change_mode`` (p2's MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) only a vehicle already in HOLD
        is moved (PX4: the reposition belongs to its loiter mode)."""
        for n, v in (("latitude", lat), ("longitude", lon), ("altitude", alt_amsl), ("yaw", yaw), ("speed", speed)):
            if math.isinf(v):
                return self.refuse("Reposition", f"{n} is infinite")
        if math.isfinite(yaw) and abs(yaw) > 100.0:
            return self.refuse("Reposition", f"yaw {yaw:.3g} rad is not plausible")
        if not self.armed or not self.in_air:
            return self._deny("Reposition", "not flying")
        if self.fs.blind is not None:
            return self._deny("Reposition", "blind landing in progress (no sensor data)")
        if not change_mode and not self._is("HOLD"):
            return self._deny("Reposition", f"in {self.mode}: set CHANGE_MODE (param2 bit 0) to switch to HOLD")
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
        if not why and math.isfinite(x) and math.isfinite(y):
            v = self.geofence.violation(frame, x, y)
            why = f"outside the geofence ({v})" if v else ""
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

    def store_of(self, mission_type: int) -> M.MissionStore:
        """The mission (0), fence (1) or rally (2) list."""
        return {M.TYPE_FENCE: self.fence, M.TYPE_RALLY: self.rally}.get(mission_type, self.mission)

    def replace_mission(self, items: list, mission_type: int = M.TYPE_MISSION) -> None:
        """The link uploaded (or cleared, with ``[]``) the mission, the fence or the rally points."""
        if mission_type == M.TYPE_ALL:
            for t in (M.TYPE_MISSION, M.TYPE_FENCE, M.TYPE_RALLY):
                self.replace_mission(list(items), t)
            return
        self.store_of(mission_type).replace(items)
        if mission_type == M.TYPE_MISSION:
            self.mission_changed()
        elif mission_type == M.TYPE_FENCE:
            self._breach = ""

    def mission_item_outside(self, item: M.MissionItem) -> str:
        """'' if an uploaded navigation item's target is inside the flight envelope and the fence
        (or cannot be judged yet: no GPS origin; the mission start checks it then), else why not."""
        frame = self.frame
        if frame is None or not item.is_nav or item.frame not in M.GLOBAL_FRAMES or item.mission_type != 0:
            return ""
        home_alt = self.home.alt if self.home and math.isfinite(self.home.alt) else frame.alt0
        return self.item_outside(item, frame, home_alt)

    def speed_limit_note(self, speed: float) -> str:
        """'' if ``speed`` (m/s) is within the envelope's limit, else what flying it will do."""
        return self.env.clamp_speed(speed)[1]

    def note_refused(self) -> None:
        """Count an input refused for its value (SYS_STATUS errors_count2)."""
        self.refused += 1

    def mission_changed(self) -> None:
        """The link replaced or cleared the mission: stop flying the old one (PX4 does the same)."""
        self.runner.finished = False
        if self.runner.active:
            self.runner.stop()
            if self.armed and self.in_air:
                self._set_mode("HOLD")
                self.nav.hold(self.latest_estimate())
                self.event(SEV_WARNING, "Mission changed in flight: holding")

    def change_speed(self, speed: float, kind: float = 1.0) -> tuple[int, str]:
        """DO_CHANGE_SPEED as a command: ``kind`` (p1) 0 / 1 horizontal, 2 climb, 3 descent speed
        of the current and later legs = ``speed`` (p2, m/s; -1 unchanged, -2 the default)."""
        if math.isinf(speed):
            return self.refuse("Change speed", "speed is infinite")
        k = int(kind) if math.isfinite(kind) else 1
        if k not in (0, 1, 2, 3):
            return self.refuse("Change speed", f"speed type (param1) {kind:g}: 0 / 1 ground, 2 climb, 3 descent")
        if not (math.isfinite(speed) and (speed > 0 or speed == -2.0)):
            return ACCEPTED, ""  # -1 (or 0): no change
        r = self.runner
        if k in (0, 1):
            if speed > 0:
                speed, said = self.env.clamp_speed(speed)
                if said:
                    self.event(SEV_WARNING, f"Change speed: {said}")
            r.speed_xy = speed if speed > 0 else math.nan
            if self.nav.behaviour == GOTO:
                self.nav.set_speed(speed if speed > 0 else self.store.get("MPC_XY_CRUISE"))
        elif k == 2:
            r.speed_up = speed if speed > 0 else math.nan
        else:
            r.speed_down = speed if speed > 0 else math.nan
        return ACCEPTED, ""

    def set_gripper(self, action: int) -> tuple[int, str]:
        """DO_GRIPPER p2: 0 release, 1 grab."""
        if action not in (0, 1):
            return self.refuse("Gripper", f"action {action} (use 0 release, 1 grab)")
        self.gripper = 1.0 if action == 0 else -1.0
        self.event(SEV_INFO, "Gripper: " + ("release" if action == 0 else "grab"))
        return ACCEPTED, ""

    def _offboard_refused(self, msg: str, why: str, key: str = "offboard-refused") -> bool:
        """A setpoint message not used, said (rate-limited) and counted; returns False."""
        self.refused += 1
        self._say_limited(f"{key}:{why}", SEV_WARNING, f"{msg} refused: {why}")  # each reason said, repeats limited
        return False

    def offboard_setpoint(self, now_us: int, frame: int, type_mask: int, x: float, y: float, z: float,
                          vx: float, vy: float, vz: float, yaw: float, yaw_rate: float,
                          afx: float = 0.0, afy: float = 0.0, afz: float = 0.0,
                          msg: str = "SET_POSITION_TARGET_LOCAL_NED") -> bool:
        """SET_POSITION_TARGET_LOCAL_NED. Frames 1 LOCAL_NED (absolute), 7 LOCAL_OFFSET_NED
        (offset, NED axes), 8 BODY_NED / 9 BODY_OFFSET_NED (offset from the current position, axes
        rotated by the current heading, as MAVProxy's ``position`` and MAVSDK's ``set_velocity_body``
        send; velocity and acceleration likewise rotated). ``type_mask`` per MAVLink (a set bit
        ignores the field): any combination of position, velocity, acceleration (afx..afz, m/s^2;
        feed-forward on an axis that also has a position or velocity, the command on an axis that
        has neither, as PX4's offboard), yaw and yaw rate; FORCE_SET with an acceleration is
        refused (PX4: "force not supported"). Returns False if not used: an unsupported frame, a
        mask that uses nothing or has unknown bits, each said in a STATUSTEXT (rate-limited).

        Hostile values (docs/ROBUSTNESS.md): a field the type_mask uses that is NaN, infinite or
        not plausible refuses the whole setpoint (it does not refresh the offboard timer either, so
        a stream of bad setpoints ends in the offboard-loss HOLD); a sane target outside the flight
        envelope is clamped to it. Both are said in a STATUSTEXT (rate-limited) and counted."""
        if frame not in OFFBOARD_FRAMES:
            return self._offboard_refused(msg, f"coordinate frame {frame} not supported (use 1 LOCAL_NED, "
                                          "7 LOCAL_OFFSET_NED, 8 BODY_NED or 9 BODY_OFFSET_NED)")
        if type_mask & ~TM_KNOWN & 0xFFFF:
            return self._offboard_refused(msg, f"type_mask {type_mask} has unknown bits (above bit 11)")
        use_pos = [not (type_mask & b) for b in (TM_X, TM_Y, TM_Z)]
        use_vel = [not (type_mask & b) for b in (TM_VX, TM_VY, TM_VZ)]
        use_acc = [not (type_mask & b) for b in (TM_AX, TM_AY, TM_AZ)]
        use_yaw = not (type_mask & TM_YAW)
        use_rate = not (type_mask & TM_YAW_RATE)
        if any(use_acc) and type_mask & TM_FORCE:
            return self._offboard_refused(msg, "force setpoints (type_mask bit 9) are not supported")
        if not (any(use_pos) or any(use_vel) or any(use_acc)):
            return self._offboard_refused(msg, f"type_mask {type_mask} uses no position, velocity or acceleration")
        env = self.env
        checks = [(n, v, lim, u) for n, v, used, lim, u in (
            ("x", x, use_pos[0], 1e5, "m"), ("y", y, use_pos[1], 1e5, "m"), ("z", z, use_pos[2], 1e5, "m"),
            ("vx", vx, use_vel[0], 1e3, "m/s"), ("vy", vy, use_vel[1], 1e3, "m/s"), ("vz", vz, use_vel[2], 1e3, "m/s"),
            ("afx", afx, use_acc[0], 100.0, "m/s^2"), ("afy", afy, use_acc[1], 100.0, "m/s^2"),
            ("afz", afz, use_acc[2], 100.0, "m/s^2"),
            ("yaw", yaw, use_yaw, 100.0, "rad"), ("yaw_rate", yaw_rate, use_rate, 100.0, "rad/s")) if used]
        for n, v, lim, u in checks:
            why = env.garbage(n, v, lim, u)
            if why:
                return self._offboard_refused("Offboard setpoint", why)
        e = self.latest_estimate()
        p = [x, y, z]
        v = [vx, vy, vz]
        a = [afx, afy, afz]
        if frame != FRAME_LOCAL_NED:
            if frame == FRAME_LOCAL_OFFSET_NED:
                c, s = 1.0, 0.0
            else:
                c, s = math.cos(e.yaw), math.sin(e.yaw)
            dx = x if use_pos[0] else 0.0
            dy = y if use_pos[1] else 0.0
            p = [e.x + c * dx - s * dy, e.y + s * dx + c * dy, e.z + (z if use_pos[2] else 0.0)]
            bvx = vx if use_vel[0] else 0.0
            bvy = vy if use_vel[1] else 0.0
            v = [c * bvx - s * bvy, s * bvx + c * bvy, vz]
            bax = afx if use_acc[0] else 0.0
            bay = afy if use_acc[1] else 0.0
            a = [c * bax - s * bay, s * bax + c * bay, afz]
            if frame != FRAME_LOCAL_OFFSET_NED:
                # a body axis used on one side only turns into both NED axes: use both or neither
                if use_vel[0] != use_vel[1]:
                    use_vel[0] = use_vel[1] = True
                if use_acc[0] != use_acc[1]:
                    use_acc[0] = use_acc[1] = True
            if use_yaw and frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
                yaw = wrap_pi(e.yaw + yaw)
        return self._offboard_store(now_us, p, v, a, use_pos, use_vel, use_acc, use_yaw, yaw, use_rate, yaw_rate)

    def _offboard_store(self, now_us, p, v, a, use_pos, use_vel, use_acc, use_yaw, yaw, use_rate,
                        yaw_rate) -> bool:
        """Clamp a resolved local NED setpoint to the envelope and make it the offboard target."""
        env = self.env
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
        ob.clear_attitude()
        ob.x, ob.y, ob.z = px, py, pz
        ob.vx, ob.vy, ob.vz = qx, qy, qz
        ob.ax = a[0] if use_acc[0] else nan
        ob.ay = a[1] if use_acc[1] else nan
        ob.az = a[2] if use_acc[2] else nan
        ob.yaw = wrap_pi(yaw) if use_yaw else nan
        ob.yaw_rate = yaw_rate if use_rate else nan
        ob.time_us = now_us
        return True

    def offboard_global(self, now_us: int, frame: int, type_mask: int, lat_int: int, lon_int: int, alt: float,
                        vx: float, vy: float, vz: float, afx: float, afy: float, afz: float, yaw: float,
                        yaw_rate: float) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT, as PX4's handler: the position (lat/lon degE7, alt m) only
        when x, y and z are all used, projected to local NED with the estimator's origin; frames 0 / 5
        AMSL and 3 / 6 relative to home (PX4: GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT; the non-INT
        numbers are their current MAVLink names); terrain frames (10, 11) refused, there is no
        terrain estimate. Velocity, acceleration and yaw as in :meth:`offboard_setpoint` (NED)."""
        msg = "SET_POSITION_TARGET_GLOBAL_INT"
        if type_mask & ~TM_KNOWN & 0xFFFF:
            return self._offboard_refused(msg, f"type_mask {type_mask} has unknown bits (above bit 11)",
                                          "offboard-global")
        use_pos = not (type_mask & (TM_X | TM_Y | TM_Z))
        if frame in (FRAME_GLOBAL_TERRAIN, FRAME_GLOBAL_TERRAIN_INT):
            return self._offboard_refused(msg, f"frame {frame} (terrain altitude) needs a terrain estimate, "
                                          "this vehicle has none", "offboard-global")
        if frame not in (FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT):
            return self._offboard_refused(msg, f"coordinate frame {frame} not supported (0 / 5 AMSL, "
                                          "3 / 6 relative to home)", "offboard-global")
        p = [math.nan] * 3
        if use_pos:
            if not (-900_000_000 <= lat_int <= 900_000_000 and -1_800_000_000 <= lon_int <= 1_800_000_000):
                return self._offboard_refused(msg, "latitude/longitude out of range", "offboard-global")
            why = self.env.garbage("alt", alt, 1e5, "m")
            if why:
                return self._offboard_refused(msg, why, "offboard-global")
            f = self.frame
            if f is None:
                return self._offboard_refused(msg, "no global position yet", "offboard-global")
            if frame in (FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT):
                home_alt = self._home_alt_amsl()
                if home_alt is None:
                    return self._offboard_refused(msg, "no home altitude", "offboard-global")
                alt = home_alt + alt
            p = list(f.to_local(lat_int * 1e-7, lon_int * 1e-7, alt))
        # the rest as a LOCAL_NED setpoint (NED velocity / acceleration), position ignored there
        local_mask = (type_mask | TM_X | TM_Y | TM_Z) if not use_pos else type_mask
        if (type_mask & (TM_X | TM_Y | TM_Z)) not in (0, 7):
            self._say_limited("offboard-global-partial", SEV_NOTICE, f"{msg}: a partial position is ignored "
                              "(x, y and z are used together, as PX4)")
        if use_pos:
            return self.offboard_setpoint(now_us, FRAME_LOCAL_NED, local_mask, p[0], p[1], p[2], vx, vy, vz, yaw,
                                          yaw_rate, afx, afy, afz, msg=msg)
        return self.offboard_setpoint(now_us, FRAME_LOCAL_NED, local_mask, 0.0, 0.0, 0.0, vx, vy, vz, yaw, yaw_rate,
                                      afx, afy, afz, msg=msg)

    def attitude_target(self, now_us: int, type_mask: int, q: tuple, roll_rate: float, pitch_rate: float,
                        yaw_rate: float, thrust: float, thrust_body: tuple = (0.0, 0.0, 0.0)) -> bool:
        """SET_ATTITUDE_TARGET, with PX4's type_mask handling (mavlink_receiver.cpp): the attitude
        unless ATTITUDE_IGNORE (128), its yaw rate (unless BODY_YAW_RATE_IGNORE) a feed-forward;
        else body rates, which need roll and pitch rates (yaw ignored: 0). The collective: the
        normalised ``thrust`` 0..1 unless THROTTLE_IGNORE (64), or ``-thrust_body[2]`` with
        THRUST_BODY_SET (32); U1 = thrust x the airframe's thrust_max (fc/control/chain.py). With the
        throttle ignored the fc's altitude law holds the altitude (PX4 would command zero thrust).
        The quaternion (w, x, y, z, body FRD -> NED) must be finite with a norm within 1 +- 0.1 (it
        is normalised); a tilt beyond 60 degrees is clamped; body rates beyond MC_*RATE_MAX are
        clamped. Returns False (said, counted) if nothing is used or a used field is bad."""
        msg = "SET_ATTITUDE_TARGET"
        if type_mask & ~AT_KNOWN & 0xFF:
            return self._offboard_refused(msg, f"type_mask {type_mask} has unknown bits (3, 4)", "attitude-refused")
        use_att = not (type_mask & AT_ATTITUDE)
        use_rates = not (type_mask & AT_ROLL_RATE) and not (type_mask & AT_PITCH_RATE)
        use_yr = not (type_mask & AT_YAW_RATE)
        if not use_att and not use_rates:
            return self._offboard_refused(msg, f"type_mask {type_mask} uses neither the attitude nor the roll and "
                                          "pitch rates", "attitude-refused")
        env = self.env
        nan = math.nan
        # the collective
        if type_mask & AT_THRUST_BODY:
            tb = tuple(thrust_body) if thrust_body is not None else (0.0, 0.0, 0.0)
            for n, v in zip(("thrust_body[0]", "thrust_body[1]", "thrust_body[2]"), tb):
                why = env.garbage(n, v, 10.0, "")
                if why:
                    return self._offboard_refused(msg, why, "attitude-refused")
            if abs(tb[0]) > 1e-3 or abs(tb[1]) > 1e-3:
                return self._offboard_refused(msg, "a thrust_body with x or y components (a multicopter thrusts "
                                              "along -z body only)", "attitude-refused")
            t = -tb[2]
        elif type_mask & AT_THROTTLE:
            t = nan
        else:
            why = env.garbage("thrust", thrust, 10.0, "")
            if why:
                return self._offboard_refused(msg, why, "attitude-refused")
            t = thrust
        if t == t and not (0.0 <= t <= 1.0):
            if not -0.05 <= t <= 1.05:
                return self._offboard_refused(msg, f"thrust {t:.3g} outside 0..1 (normalised)", "attitude-refused")
            t = min(max(t, 0.0), 1.0)
        ob = self.nav.offboard
        if use_att:
            try:
                w, x, y, z = (float(c) for c in q)
            except (TypeError, ValueError):
                return self._offboard_refused(msg, "quaternion is not 4 numbers", "attitude-refused")
            n2 = w * w + x * x + y * y + z * z
            if not math.isfinite(n2):
                return self._offboard_refused(msg, "quaternion is not finite", "attitude-refused")
            n = math.sqrt(n2)
            if abs(n - 1.0) > QUAT_NORM_TOL:
                return self._offboard_refused(msg, f"quaternion norm {n:.3g} is not 1", "attitude-refused")
            roll, pitch, yaw = euler_from_quat(w / n, x / n, y / n, z / n)
            yr = nan
            if use_yr:
                why = env.garbage("body_yaw_rate", yaw_rate, 100.0, "rad/s")
                if why:
                    return self._offboard_refused(msg, why, "attitude-refused")
                yr = yaw_rate
            roll, pitch, clamped = clamp_tilt(roll, pitch, ATT_TILT_MAX_RAD)
            if clamped:
                self._say_limited("attitude-clamped", SEV_WARNING, f"{msg}: tilt clamped to "
                                  f"{math.degrees(ATT_TILT_MAX_RAD):.0f} deg")
            ob.clear_position()
            ob.att_mode = ATT_ANGLE
            ob.roll, ob.pitch, ob.yaw, ob.yaw_rate = roll, pitch, yaw, yr
        else:
            rates = [roll_rate, pitch_rate, yaw_rate if use_yr else 0.0]
            for i, (n, v, pn) in enumerate(zip(("body_roll_rate", "body_pitch_rate", "body_yaw_rate"), rates,
                                               ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"))):
                why = env.garbage(n, v, 100.0, "rad/s")
                if why:
                    return self._offboard_refused(msg, why, "attitude-refused")
                lim = math.radians(self.store.get(pn) if pn in self.store else 220.0)
                if abs(v) > lim:
                    rates[i] = math.copysign(lim, v)
                    self._say_limited("attitude-rate-clamped", SEV_WARNING, f"{msg}: {n} clamped to "
                                      f"{math.degrees(lim):.0f} deg/s")
            ob.clear_position()
            ob.att_mode = ATT_RATE
            ob.rate_p, ob.rate_q, ob.rate_r = rates
            ob.yaw = ob.yaw_rate = nan
        ob.thrust = t
        ob.time_us = now_us
        return True

    # --- manual control (MANUAL_CONTROL) ----------------------------------------------------
    def manual_control(self, now_us: int, x: int, y: int, z: int, r: int, buttons: int = 0,
                       source: tuple = ()) -> bool:
        """MANUAL_CONTROL as PX4 reads it (fc/manual.py): x pitch (forward +), y roll (right +),
        r yaw, each +-1000; z throttle 0..1000 (500 centre). INT16_MAX: axis not used (centre).
        COM_RC_IN_MODE: 0 RC only and 4 disabled ignore it (said once a while); 1 and 2 take any
        source; 3 keeps the first source until it is lost (COM_RC_LOSS_T). A value outside +-1000
        refuses the whole message (said, counted): nothing changes. Returns True if used."""
        mode = int(round(self._param("COM_RC_IN_MODE", 3)))
        if mode in (0, 4):
            self._say_limited("manual-ignored", SEV_WARNING, "MANUAL_CONTROL ignored: COM_RC_IN_MODE "
                              f"{mode} ({'RC only, and there is no RC receiver' if mode == 0 else 'manual control disabled'})",
                              5.0)
            return False
        vals = (("x", x), ("y", y), ("z", z), ("r", r))
        for n, v in vals:
            if not isinstance(v, int) or (v != MAN.INT16_MAX and not -MAN.STICK_MAX <= v <= MAN.STICK_MAX):
                self.refused += 1
                self._say_limited(f"manual-refused:{n}", SEV_WARNING, f"MANUAL_CONTROL refused: {n} = {v} outside "
                                  f"+-{MAN.STICK_MAX}")
                return False
        m = self.nav.sticks
        src = tuple(source)
        if mode == 3 and m.source and src != m.source and self._manual_fresh(now_us):
            self._say_limited("manual-second", SEV_NOTICE, f"MANUAL_CONTROL from {src} ignored: COM_RC_IN_MODE 3 "
                              f"keeps the first source {m.source}", 5.0)
            return False
        m.pitch = MAN.stick_from_mavlink(x)
        m.roll = MAN.stick_from_mavlink(y)
        m.yaw = MAN.stick_from_mavlink(r)
        m.throttle = MAN.stick_from_mavlink(z, throttle=True)
        m.buttons = int(buttons) & 0xFFFF
        m.time_us = now_us
        m.source = src
        if self._rc_lost:
            self._rc_lost = False
            self.event(SEV_INFO, "Manual control regained")
        return True

    def _param(self, name: str, default: float) -> float:
        """A parameter of another module (fc/sys_params.py), or its default in a store without it."""
        st = self.store
        return st.get(name) if name in st else default

    def _manual_fresh(self, now_us: int | None = None) -> bool:
        now = self.now_us if now_us is None else now_us
        t = self.nav.sticks.time_us
        return t >= 0 and 0 <= now - t <= self._param("COM_RC_LOSS_T", 0.5) * 1e6

    def _manual_unusable(self) -> str:
        """'' when the sticks can fly a manual mode, else why not."""
        mode = int(round(self._param("COM_RC_IN_MODE", 3)))
        if mode in (0, 4):
            return f"manual control input disabled (COM_RC_IN_MODE {mode})"
        if not self._manual_fresh():
            return "no manual control input (MANUAL_CONTROL)"
        return ""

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

    def item_outside(self, it: M.MissionItem, frame: LocalFrame, home_alt: float) -> str:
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
        if not why and math.isfinite(x) and math.isfinite(y):
            v = self.geofence.violation(frame, x, y)
            why = f"geofence violation ({v})" if v else ""
        return f"item {it.seq}: {why}" if why else ""

    def gcs_heartbeat(self, now_us: int) -> None:
        self._last_gcs_hb_us = now_us
        self._last_gcs_hb_wall = self.clock()
        if self._dl_lost:
            self._dl_lost = False
            self.fs.dll_land_at_us = None  # NAV_DLL_ACT 1: the link is back, keep holding
            self.event(SEV_INFO, "Data link regained")

    def estimator_reset(self, reason: str, clock_restart: bool = False) -> None:
        """The estimator was reset under the commander (fc.stack.FlightStack: a new simulation, or
        the fc started on a vehicle that was not at rest): disarm (``reason``), forget home and
        the local frame (they came from the old estimate), clear the failsafe timers. With
        ``clock_restart`` the simulated clock went back: every stamp in simulated time is
        forgotten (the offboard setpoint's, the commander period's, the rate limits'). Parameters,
        the mission (back to its first item) and the ground stations' state are kept."""
        if self.armed:
            self._do_disarm(reason)
        self._imu_realign = False  # (a new estimator)
        self.in_air = False
        self._flew = False
        self.runner.stop()
        self.runner.finished = False
        self.fs.reset()
        self.home = None
        self.home_version += 1
        self._frame = None
        self.critical = False
        self._breach = ""
        self._takeoff_rel = math.nan  # (a take-off asked for before: not flown on an estimate reset)
        self.nav.idle(self.est)
        if clock_restart:
            self._last_us = None
            self._fence_due_us = 0
            self.now_us = 0
            self._ground_since_us = 0
            self._last_gcs_hb_us = None
            self._said.clear()
            self.nav.offboard.time_us = -1
            if len(self.mission):
                self.mission.set_current(0)
        self.changed = True

    # --- helpers --------------------------------------------------------------------------------
    def _offboard_fresh(self, now_us: int) -> bool:
        t = self.nav.offboard.time_us
        return t >= 0 and (now_us - t) <= self.store.get("COM_OF_LOSS_T") * 1e6

    def _stop_point(self, e: StateEstimate) -> tuple[float, float, float]:
        """Where to hold when switching to HOLD (and where LAND and RTL start): where the vehicle
        comes to rest braking, at the current altitude; local NED, m. The reference chain's own
        rest point (ControllerStatus.rest_x / rest_y, exact for this fc's reference) when it
        runs, else :func:`braking_stop` from the estimate's velocity. Holding the current position
        instead pulls a moving vehicle back over the distance it takes to stop (2.6 m from 3.8 m/s)."""
        st = self.core.controller_status()
        x, y = st.rest_x, st.rest_y
        if x - x == 0.0 and y - y == 0.0:
            return x, y, e.z
        store = self.store  # (a store without the reference's parameters: the estimate's position)
        if "MPC_ACC_HOR" not in store or "MPC_JERK_AUTO" not in store:
            return e.x, e.y, e.z
        return braking_stop(e, store.get("MPC_ACC_HOR"), store.get("MPC_JERK_AUTO"))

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
        while r.requests:
            req = r.requests.pop(0)
            if req[0] == "rtl":  # NAV_RETURN_TO_LAUNCH: RTL flies the rest (PX4 issues the command)
                self.event(SEV_INFO, "Mission: return to launch")
                self._mission_done_told = True
                if self.rtl()[0] != ACCEPTED:
                    self.land()
            elif req[0] == "set_home":
                self.set_home(*req[1:])
            elif req[0] == "say":
                self.event(req[1], req[2])

    def set_home(self, lat: float = math.nan, lon: float = math.nan, alt_amsl: float = math.nan
                 ) -> tuple[int, str]:
        """DO_SET_HOME: home here (no arguments, or NaN), else at (lat, lon, alt AMSL)."""
        frame = self.frame
        if frame is None:
            return self._deny("Set home", "no global position")
        if not (math.isfinite(lat) and math.isfinite(lon)):
            self._set_home(self.latest_estimate())
        else:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt_amsl)):
                return self.refuse("Set home", "position out of range")
            x, y, z = frame.to_local(lat, lon, alt_amsl)
            yaw = self.home.yaw if self.home is not None else self.latest_estimate().yaw
            self.home = Home(lat, lon, alt_amsl, x, y, z, yaw)
            self.home_version += 1
        self.event(SEV_INFO, f"Home set at {self.home.alt:.1f} m AMSL")
        return ACCEPTED, ""

    def land_start(self, now_us: int | None = None) -> tuple[int, str]:
        """MAV_CMD_DO_LAND_START: fly the mission from its DO_LAND_START marker."""
        k = self.runner.land_start_index()
        if k < 0:
            return self._deny("Land start", "no DO_LAND_START in the mission")
        self.mission.set_current(k)
        self.runner.finished = False
        return self.mission_start(math.nan, now_us)

    # --- geofence -------------------------------------------------------------------------------
    def fence_violation(self, x: float, y: float, z: float) -> str:
        """'' if the local point is inside the uploaded fence and GF_MAX_HOR_DIST / GF_MAX_VER_DIST
        of home, else which limit it breaks."""
        why = self.geofence.violation(self.frame, x, y)
        if why:
            return f"geofence: {why}"
        hx, hy, hz = self._home_xyz()
        env = self.env
        if math.hypot(x - hx, y - hy) > env.max_hor:
            return f"more than GF_MAX_HOR_DIST {env.max_hor:g} m from home"
        if hz - z > env.max_ver:
            return f"more than GF_MAX_VER_DIST {env.max_ver:g} m above home"
        return ""

    def _fence_step(self, now_us: int, est: StateEstimate) -> None:
        """In the air, every FENCE_CHECK_S: a breach triggers GF_ACTION once (until back inside)."""
        if now_us < self._fence_due_us:
            return
        self._fence_due_us = now_us + int(FENCE_CHECK_S * 1e6)
        why = self.fence_violation(est.x, est.y, est.z)
        if not why and self.store.get("GF_PREDICT"):
            # PX4's GF_PREDICT: a breach is declared as soon as the point the vehicle would stop
            # at is outside; GF_ACTION's HOLD then holds the last stop point found inside
            stop = self._stop_point(est)
            why = self.fence_violation(*stop)
            if why:
                why = f"predicted: {why}"
            else:
                self._safe_stop = stop
        if not why:
            if self._breach:
                if self._inside_since_us is None:
                    self._inside_since_us = now_us
                elif now_us - self._inside_since_us >= FENCE_CLEAR_US:  # (no warning per noise crossing)
                    if not self._breach.startswith("predicted"):
                        self.event(SEV_INFO, "Geofence: back inside")
                    self._breach = ""
            return
        self._inside_since_us = None
        if self._breach:
            return
        self._breach = why
        act = int(self.store.get("GF_ACTION"))
        if act == GF_NONE:
            return
        what = {GF_HOLD: "HOLD", GF_RETURN: "RTL", GF_TERMINATE: "LAND (no flight termination here)",
                GF_LAND: "LAND"}.get(act, "warning")
        self.event(SEV_CRITICAL, f"Geofence breached ({why}): {what}")
        # a predicted breach stops at the last stop point found inside (this one is outside)
        stop = self._safe_stop if why.startswith("predicted") and self._safe_stop else self._stop_point(est)
        if act == GF_HOLD:
            self.runner.stop()
            self._set_mode("HOLD", announce=False)
            self.nav.hold(est, *stop)
        elif act == GF_RETURN:
            if self.rtl(stop=stop)[0] != ACCEPTED:
                self.land(stop=stop)
        elif act in (GF_TERMINATE, GF_LAND):
            self.land(stop=stop)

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
        armed = self.control_mode.armed
        if not armed and est.pos_valid and finite and (self.home is None or not math.isfinite(self.home.lat)) \
                and self.frame is not None:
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
            self._ground_imu(dt)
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
            if not why:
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
        if self.in_air:
            self._manual_loss(now_us, est)
            self._fence_step(now_us, est)

        # on the ground: idle unless something asks to fly
        if not self.in_air:
            mt = (self.main_mode, self.sub_mode)
            if mt == _OFFBOARD_T:
                if self._offboard_wants_up(nav.offboard, est):
                    self._lift_off()
                    nav.start_offboard(est)
            elif mt == _POSCTL_T or mt == _ALTCTL_T:
                # PX4's manual take-off: the throttle stick above the dead zone asks to climb
                if self._manual_fresh(now_us) and nav.manual_climb() < -0.1:
                    self._lift_off()
                    nav.start_manual(est, POSCTL_KIND if mt == _POSCTL_T else ALTCTL_KIND)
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
            text = self.return_.update(dt, est)
            if text:
                self.event(SEV_INFO, text)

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
        self.control_mode.adapt = not ((self.in_air and nav.ground_time > 0.0) or nav.behaviour == LAND)
        self._auto_disarm(now_us)
        return sp

    def _offboard_wants_up(self, ob, est: StateEstimate) -> bool:
        """On the ground in OFFBOARD: does the target ask to fly? A position above, a climb rate, an
        upward acceleration command, or (attitude / rate targets) a collective above
        navigator.CONTACT_T_THR of the hover thrust, the land detector's ground-contact limit (no
        take-off-land flicker); a target that lets the fc hold the altitude does not."""
        if ob.att_mode:
            t = ob.thrust
            return t == t and t * self.vehicle.thrust_max > CONTACT_T_THR * self._hover_thrust()
        return ((math.isfinite(ob.z) and ob.z < est.z - 0.15) or (math.isfinite(ob.vz) and ob.vz < -0.1)
                or (math.isfinite(ob.az) and not math.isfinite(ob.z) and not math.isfinite(ob.vz) and ob.az < -0.1))

    def _manual_loss(self, now_us: int, est: StateEstimate) -> None:
        """Manual-control loss (PX4's RC loss failsafe), in the air in POSCTL / ALTCTL: no
        MANUAL_CONTROL for COM_RC_LOSS_T -> NAV_RCL_ACT: 1 HOLD, 2 RTL (LAND without home),
        3 LAND; 0 holds as well (the mode cannot fly without sticks). Said once, until the sticks
        come back (a new MANUAL_CONTROL) and a manual mode is selected again."""
        if self._rc_lost or (self.main_mode, self.sub_mode) not in _MANUAL_TS or self._manual_fresh(now_us):
            return
        self._rc_lost = True
        act = int(round(self._param("NAV_RCL_ACT", 2)))
        fs = self.fs
        wall = self.clock()
        if act == 3:
            self.event(SEV_CRITICAL, "Manual control lost: LAND")
            fs.note("manual_control_lost", now_us, wall, "LAND")
            self.land()
        elif act == 2 and self.home is not None:
            self.event(SEV_CRITICAL, "Manual control lost: RTL")
            fs.note("manual_control_lost", now_us, wall, "RTL")
            if self.rtl()[0] != ACCEPTED:
                self.land()
        else:
            what = "HOLD" if act in (0, 1) else "LAND (no home for RTL)"
            self.event(SEV_CRITICAL, f"Manual control lost: {what}")
            fs.note("manual_control_lost", now_us, wall, what)
            if act == 2:
                self.land()
            else:
                self._set_mode("HOLD", announce=False)
                self.nav.hold(est, *self._stop_point(est))

    def _thrust_ratio(self) -> float:
        """The controller's last collective thrust over the hover thrust of its own mass estimate
        (the airframe's nominal mass when there is none). PX4's land detector likewise compares
        with its hover-thrust estimate: with a payload on board the nominal hover thrust is the
        wrong yardstick (0.636 kg against 0.486 kg kept a softly tuned ASMC above the threshold
        on the ground)."""
        thrust, h = self.core.thrust_and_hover_n()
        return thrust / self._hover_thrust(h)

    def _failsafes(self, now_us: int, est: StateEstimate, dt: float) -> None:
        """The failsafes that land or hold (fc/failsafe.py); only in the air."""
        if not self.in_air:
            return
        fs = self.fs
        b = self.battery  # low battery: COM_LOW_BAT_ACT, once per warning level (fc/failsafe.py)
        if b is not None and b.warning > fs.bat_warning:
            sev, text, action = fs.battery_step(b.warning, int(self.store.get("COM_LOW_BAT_ACT")), b.remaining,
                                                now_us, self.clock())
            landing = self._is("LAND") or (self._is("RTL") and self.return_.landing)
            self.event(sev, text + (" (already landing)" if action and landing else ""))
            if action and not landing and (action == "LAND" or self.rtl()[0] != ACCEPTED):
                self.land()
        # data-link loss, on the WALL clock (ground stations live in real time)
        if self._last_gcs_hb_wall is not None and not self._dl_lost \
                and (act := int(round(self.store.get("NAV_DLL_ACT")))):
            wall = self.clock()
            if wall - self._last_gcs_hb_wall > self.store.get("COM_DL_LOSS_T"):
                self._dl_lost = True
                if act == 1:
                    self.event(SEV_CRITICAL, "Data link lost: HOLD, then LAND in "
                               f"{self.store.get('COM_DLL_LAND_T'):g} s")
                    fs.note("data_link_lost", now_us, wall, "HOLD then LAND")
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
            core = self.core
            why = fs.estimator_step(est, core.estimator_status(), core.controller_status(),
                                    self.control_mode.adapt, self._fs_dt)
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
        landing = self._is("LAND") or (self._is("RTL") and self.return_.landing)
        if not any(r["name"] == name and r["safe_t_us"] is None for r in fs.history):
            fs.note(name, self.now_us, self.clock(), "LAND")
        fs.active = fs.active or name
        if not landing:
            self.event(SEV_CRITICAL, f"{self.FAILSAFE_TEXT.get(name, name)}: LAND")
            self.land()

    def _achieved_torque(self) -> tuple[float, float, float]:
        st = self.core.controller_status()
        return st.tx, st.ty, st.tz

    def _new_dr(self) -> AttitudeDR:
        """Attitude dead reckoning from the last good sample's estimate; the rotors' torque state is
        the estimator's lagged wrench (what they produce, not the last command: the controller's
        commands switch from step to step, the rotors low-pass them)."""
        return AttitudeDR(self.vehicle, *self.fs.good, torque=self.core.estimator_status().torque_lagged)

    def _hover_thrust(self, h: float | None = None) -> float:
        """N: the controller's hover thrust (``h``, else the core's now), or that of the airframe's
        nominal mass when the controller has none."""
        if h is None:
            h = self.core.thrust_and_hover_n()[1]
        return h if 0.0 < h < math.inf else self.vehicle.mass * G

    def _set_override(self, thrust_n: float) -> None:
        self.control_mode.blind_thrust_n = thrust_n

    def _ground_imu(self, dt: float) -> None:
        """Disarmed, IMU data missing or out of range (or just after a blind landing): COM_SNS_BAD_T
        of it marks the inertial estimate untrusted, as a blind landing does; once the data is usable
        again the estimator re-aligns at rest (arming waits for it to converge)."""
        fs = self.fs
        if fs.imu_step(self.core.sample, dt, False):
            if not self._imu_realign:
                self._imu_realign = True
                self.event(SEV_WARNING, "IMU data unusable: arming blocked until it is back")
        elif self._imu_realign and fs.imu_bad_s == 0.0:
            self._imu_realign = False
            reason = "IMU data usable again"
            if self.on_realign is not None:
                self.on_realign(reason)
            else:
                self.core.reset_estimator()
                self.estimator_reset(reason)
            self.event(SEV_NOTICE, "IMU data usable again: estimator aligning at rest")

    def _start_blind(self, name: str) -> None:
        """No usable sensor data in the air: the open-loop landing of fc/failsafe.py."""
        fs = self.fs
        z, vz = self._last_z, self._last_vz
        home_z = self.home.z if self.home is not None else 0.0
        fs.blind = BlindLanding(home_z - z, vz, self.store.get("MPC_LAND_SPEED"))
        fs.active = name
        self._imu_realign = True  # what the estimator integrated meanwhile is not trusted again
        if name == "estimate_nonfinite":
            fs.good = self._last_att  # the last finite estimate's attitude
            fs.dr = None
        fs.note(name, self.now_us, self.clock(), "blind landing")
        self.runner.stop()
        self._set_mode("LAND", announce=False)
        self.changed = True
        self.control_mode.adapt = False  # no adaptation on what is left
        if fs.dr is None:
            fs.dr = self._new_dr()
        self.control_mode.blind_dr = fs.dr
        self.event(SEV_CRITICAL, f"{self.FAILSAFE_TEXT.get(name, name)}: blind landing, motors off in "
                   f"{fs.blind.duration_s:.1f} s")

    def _blind_sample_level(self) -> bool:
        """Attitude hold during the blind landing: only on a gyro that still works (the accel was
        the bad one) and a finite attitude estimate; never on a frozen or lost stream."""
        if self.fs.active not in ("sensor_bad",):
            return False
        e = self.est
        return (gyro_usable(self.core.sample)
                and all(math.isfinite(v) for v in (e.roll, e.pitch, e.p, e.q, e.r)))

    def _blind_step(self, dt: float, level: bool = False) -> Setpoint:
        b = self.fs.blind
        b.t += dt
        cm = self.control_mode
        cm.blind_level = level
        cm.blind_dt = dt
        if b.done:
            self._do_disarm("blind landing complete, motors stopped")
            self.nav.idle(self.est)
            return self.nav.sp
        self._set_override(b.ratio() * self._hover_thrust())
        return self.nav.sp

    def decides_first(self, sample: SensorSample, est: StateEstimate) -> bool:
        """Must the commander step on this sample before the motors fly it? Normally the host
        flies the last setpoint and steps the commander after its reply (fc.stack.FlightStack);
        but a failsafe flying open loop or on dead-reckoned attitude (the blind landing, a bad
        IMU run), or a sample or estimate that can start one (IMU data unusable, an estimate
        not finite), is decided on before the motor command, on this very sample: the fault
        reaction is never a sample late (the blind landing's drift doubled when it was)."""
        fs = self.fs
        return (fs.dr is not None or fs.blind is not None or not _est_finite(est)
                or not imu_usable(sample))

    def sensor_gap(self, gap_s: float, dt: float) -> Setpoint | None:
        """``--realtime``: a timer tick without a new sample, ``gap_s`` seconds after the last one.
        Returns the setpoint when the host must run ``core.control`` with :attr:`control_mode` and
        send the motors now (a dead-reckoned hold or a blind landing is flying, or the blind
        landing has just stopped the motors), else None."""
        fs = self.fs
        if not self.armed:
            return None
        if fs.blind is None:
            if not self.in_air or gap_s < COAST_AFTER_S:
                return None
            if not fs.coasting:  # a short gap: level the dead-reckoned attitude, hover thrust
                fs.coasting = True
                e = self.est
                fs.good = (e.roll, e.pitch, e.p, e.q, e.r)  # the last sample's estimate
                fs.dr = self._new_dr()
                n = max(1, int(gap_s / 0.002))  # the simulator held the last command meanwhile
                for _ in range(n):
                    fs.dr.step(*self._achieved_torque(), gap_s / n)
                self.control_mode.blind_dr = fs.dr
                self.control_mode.blind_level = False
            if gap_s < self.store.get("COM_SNS_LOSS_T"):
                self.control_mode.blind_dt = dt
                self._set_override(self._hover_thrust())
                return self.nav.sp
            fs.coasting = False
            self._start_blind("sensor_lost")
        return self._blind_step(dt)

    def _auto_disarm(self, now_us: int) -> None:
        if not self.armed or self.in_air:
            return
        limit = self.store.get("COM_DISARM_LAND") if self._flew else self.store.get("COM_DISARM_PRFLT")
        if limit > 0 and (now_us - self._ground_since_us) > limit * 1e6:
            self._do_disarm("landed" if self._flew else "no takeoff after arming")
