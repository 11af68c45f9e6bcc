"""Mission items, their validation, the on-board mission store and the local <-> global projection.

No I/O. Items are kept exactly as MISSION_ITEM_INT carries them (x, y in degE7 for global frames)
so a download returns what was uploaded. The GCS link does the protocol; the navigator flies
:class:`MissionStore` items through :func:`to_local`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from fc.geometry import LocalFrame

# MAV_CMD: what a mission may hold (QGroundControl's PX4 multicopter list) ----------------------
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
CONDITION_YAW = 115
DO_JUMP = 177
DO_CHANGE_SPEED = 178
DO_SET_HOME = 179
DO_LAND_START = 189
DO_GRIPPER = 211
# camera, mount, ROI, servo: accepted, stored, announced and ignored (no payload here)
PAYLOAD_COMMANDS = {
    183: "DO_SET_SERVO", 187: "DO_SET_ACTUATOR", 195: "DO_SET_ROI_LOCATION", 196: "DO_SET_ROI_WPNEXT_OFFSET",
    197: "DO_SET_ROI_NONE", 201: "DO_SET_ROI", 203: "DO_DIGICAM_CONTROL", 204: "DO_MOUNT_CONFIGURE",
    205: "DO_MOUNT_CONTROL", 206: "DO_SET_CAM_TRIGG_DIST", 214: "DO_SET_CAM_TRIGG_INTERVAL",
    530: "SET_CAMERA_MODE", 531: "SET_CAMERA_ZOOM", 532: "SET_CAMERA_FOCUS", 1000: "DO_GIMBAL_MANAGER_PITCHYAW",
    1001: "DO_GIMBAL_MANAGER_CONFIGURE", 2000: "IMAGE_START_CAPTURE", 2001: "IMAGE_STOP_CAPTURE",
    2003: "DO_TRIGGER_CONTROL", 2500: "VIDEO_START_CAPTURE", 2501: "VIDEO_STOP_CAPTURE", 31: "NAV_LOITER_TO_ALT",
}
# fence (mission_type 1) and rally (mission_type 2) items
FENCE_RETURN_POINT = 5000
FENCE_POLYGON_INCLUSION = 5001
FENCE_POLYGON_EXCLUSION = 5002
FENCE_CIRCLE_INCLUSION = 5003
FENCE_CIRCLE_EXCLUSION = 5004
RALLY_POINT = 5100

# NAV_LOITER_TO_ALT (31) is offered by QGC; it is flown as a waypoint (a multicopter's loiter is a hover)
NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF, 31}
DO_COMMANDS = {DO_CHANGE_SPEED, DO_GRIPPER, DO_JUMP, DO_SET_HOME, DO_LAND_START, CONDITION_YAW, NAV_DELAY,
               NAV_RETURN_TO_LAUNCH} | (set(PAYLOAD_COMMANDS) - {31})
SUPPORTED_COMMANDS = NAV_COMMANDS | DO_COMMANDS
FENCE_COMMANDS = {FENCE_RETURN_POINT, FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION, FENCE_CIRCLE_INCLUSION,
                  FENCE_CIRCLE_EXCLUSION}
RALLY_COMMANDS = {RALLY_POINT}
POSITIONED_DO = {195, 201}  # DO_SET_ROI_LOCATION, DO_SET_ROI: DO items with a position

COMMAND_NAMES = {
    NAV_WAYPOINT: "WAYPOINT", NAV_LOITER_UNLIM: "LOITER_UNLIM", NAV_LOITER_TIME: "LOITER_TIME",
    NAV_RETURN_TO_LAUNCH: "RETURN_TO_LAUNCH", NAV_LAND: "LAND", NAV_TAKEOFF: "TAKEOFF", NAV_DELAY: "DELAY",
    CONDITION_YAW: "CONDITION_YAW", DO_JUMP: "DO_JUMP", DO_CHANGE_SPEED: "CHANGE_SPEED", DO_SET_HOME: "SET_HOME",
    DO_LAND_START: "LAND_START", DO_GRIPPER: "GRIPPER", FENCE_RETURN_POINT: "FENCE_RETURN_POINT",
    FENCE_POLYGON_INCLUSION: "FENCE_POLYGON_INCLUSION", FENCE_POLYGON_EXCLUSION: "FENCE_POLYGON_EXCLUSION",
    FENCE_CIRCLE_INCLUSION: "FENCE_CIRCLE_INCLUSION", FENCE_CIRCLE_EXCLUSION: "FENCE_CIRCLE_EXCLUSION",
    RALLY_POINT: "RALLY_POINT", **PAYLOAD_COMMANDS,
}

# MAV_MISSION_TYPE
TYPE_MISSION, TYPE_FENCE, TYPE_RALLY, TYPE_ALL = 0, 1, 2, 255

# MAV_FRAME
FRAME_GLOBAL = 0  # lat/lon, alt AMSL
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2  # DO_* items: no position
FRAME_GLOBAL_RELATIVE_ALT = 3  # alt above home
FRAME_GLOBAL_INT = 5  # deprecated alias of 0
FRAME_GLOBAL_RELATIVE_ALT_INT = 6  # deprecated alias of 3
GLOBAL_FRAMES = {FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT}
RELATIVE_FRAMES = {FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT}

# MAV_MISSION_RESULT
MISSION_ACCEPTED = 0
MISSION_ERROR = 1
MISSION_UNSUPPORTED_FRAME = 2
MISSION_UNSUPPORTED = 3
MISSION_NO_SPACE = 4
MISSION_INVALID = 5
MISSION_INVALID_PARAM1 = 6
MISSION_INVALID_PARAM2 = 7
MISSION_INVALID_PARAM4 = 9
MISSION_INVALID_PARAM5_X = 10
MISSION_INVALID_PARAM6_Y = 11
MISSION_INVALID_PARAM7 = 12
MISSION_INVALID_SEQUENCE = 13
MISSION_DENIED = 14
MISSION_OPERATION_CANCELLED = 15

MAX_ITEMS = 500


@dataclass(slots=True)
class MissionItem:
    """One MISSION_ITEM_INT, as sent. x, y: degE7 in global frames (metres*1e4 in local ones)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = math.nan
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = 0

    @property
    def lat(self) -> float:
        return self.x * 1e-7

    @property
    def lon(self) -> float:
        return self.y * 1e-7

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS

    @property
    def has_position(self) -> bool:
        """The item carries a position (navigation items, fence and rally points, ROI)."""
        return self.command in NAV_COMMANDS or self.command in FENCE_COMMANDS or self.command in RALLY_COMMANDS \
            or self.command in POSITIONED_DO

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, str(self.command))


def item_from_float(seq, frame, command, current, autocontinue, p1, p2, p3, p4, x, y, z, mission_type=0):
    """Legacy MISSION_ITEM (float lat/lon in degrees) -> MissionItem (degE7). NaN x/y stay invalid
    (encoded as INT32_MIN so :func:`validate_item` refuses them for nav items)."""

    def e7(v: float) -> int:
        if not math.isfinite(v):
            return -(2 ** 31)
        return int(round(v * 1e7)) if frame in GLOBAL_FRAMES else int(round(v * 1e4))

    return MissionItem(int(seq), int(frame), int(command), int(current), int(autocontinue), float(p1),
                       float(p2), float(p3), float(p4), e7(x), e7(y), float(z), int(mission_type))


def _position(item: MissionItem) -> tuple[int, str]:
    if item.frame not in GLOBAL_FRAMES:
        return MISSION_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame} not supported (use 0, 3 or 6)"
    if not (-900000000 <= item.x <= 900000000):
        return MISSION_INVALID_PARAM5_X, f"item {item.seq}: latitude out of range"
    if not (-1800000000 <= item.y <= 1800000000):
        return MISSION_INVALID_PARAM6_Y, f"item {item.seq}: longitude out of range"
    return MISSION_ACCEPTED, ""


def validate_item(item: MissionItem, mission_type: int = TYPE_MISSION) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of one item of a ``mission_type`` list: MISSION_ACCEPTED and ''
    when it can be flown (a mission), enforced (a fence) or returned to (rally)."""
    c = item.command
    if mission_type == TYPE_FENCE:
        if c not in FENCE_COMMANDS:
            return MISSION_ERROR, f"fence item {item.seq}: command {c} is not a fence item"
        r = _position(item)
        if r[0] != MISSION_ACCEPTED:
            return r
        if c in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION) and not (
                math.isfinite(item.param1) and item.param1 >= 3):
            return MISSION_INVALID_PARAM1, f"fence item {item.seq}: a polygon has at least 3 vertices (p1)"
        if c in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION) and not (
                math.isfinite(item.param1) and item.param1 > 0):
            return MISSION_INVALID_PARAM1, f"fence item {item.seq}: a circle's radius (p1) must be > 0 m"
        return MISSION_ACCEPTED, ""
    if mission_type == TYPE_RALLY:
        if c not in RALLY_COMMANDS:
            return MISSION_ERROR, f"rally item {item.seq}: command {c} is not a rally point"
        r = _position(item)
        if r[0] == MISSION_ACCEPTED and not math.isfinite(item.z):
            return MISSION_INVALID_PARAM7, f"rally item {item.seq}: altitude is not a number"
        return r
    if c in FENCE_COMMANDS or c in RALLY_COMMANDS:
        return MISSION_ERROR, f"item {item.seq}: {COMMAND_NAMES[c]} belongs to the fence / rally list"
    if c not in SUPPORTED_COMMANDS:
        return MISSION_UNSUPPORTED, f"item {item.seq}: command {c} not supported"
    if c in DO_COMMANDS:
        if c == DO_CHANGE_SPEED:
            if not math.isfinite(item.param2):
                return MISSION_INVALID_PARAM2, f"item {item.seq}: DO_CHANGE_SPEED speed (p2) is not a number"
        elif c == DO_GRIPPER:
            if not math.isfinite(item.param2) or int(item.param2) not in (0, 1):
                return MISSION_INVALID_PARAM2, f"item {item.seq}: DO_GRIPPER action (p2) must be 0 release or 1 grab"
        elif c == DO_JUMP:
            if not (math.isfinite(item.param1) and item.param1 >= 0 and float(item.param1).is_integer()):
                return MISSION_INVALID_PARAM1, f"item {item.seq}: DO_JUMP target (p1) must be an item number"
            if not (math.isfinite(item.param2) and float(item.param2).is_integer() and item.param2 >= -1):
                return MISSION_INVALID_PARAM2, f"item {item.seq}: DO_JUMP repeat count (p2) must be >= 0 (-1: always)"
        elif c == NAV_DELAY:
            if not (math.isfinite(item.param1) and item.param1 >= 0):
                return MISSION_INVALID_PARAM1, f"item {item.seq}: NAV_DELAY time (p1) must be >= 0 s"
        elif c == CONDITION_YAW:
            if not math.isfinite(item.param1):
                return MISSION_INVALID_PARAM1, f"item {item.seq}: CONDITION_YAW angle (p1) is not a number"
        elif c == DO_SET_HOME and not (math.isfinite(item.param1) and item.param1 >= 0.5):
            r = _position(item)
            if r[0] != MISSION_ACCEPTED:
                return r
            if not math.isfinite(item.z):
                return MISSION_INVALID_PARAM7, f"item {item.seq}: DO_SET_HOME altitude is not a number"
        return MISSION_ACCEPTED, ""
    # navigation items need a position frame
    if item.frame not in GLOBAL_FRAMES:
        return MISSION_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame} not supported (use 0, 3 or 6)"
    if not math.isfinite(item.z):
        return MISSION_INVALID_PARAM7, f"item {item.seq}: altitude is not a number"
    if c == NAV_TAKEOFF:
        # lat/lon are not used (vertical take-off at the current position)
        return MISSION_ACCEPTED, ""
    if c == NAV_LAND and item.x == 0 and item.y == 0:
        return MISSION_ACCEPTED, ""  # land at the current position
    r = _position(item)
    if r[0] != MISSION_ACCEPTED:
        return r
    if c == NAV_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0):
        return MISSION_INVALID_PARAM1, f"item {item.seq}: LOITER_TIME time (p1) must be >= 0 s"
    if c == NAV_WAYPOINT and math.isfinite(item.param1) and item.param1 < 0:
        return MISSION_INVALID_PARAM1, f"item {item.seq}: WAYPOINT hold time (p1) must be >= 0 s"
    return MISSION_ACCEPTED, ""


def validate_list(items: list[MissionItem], mission_type: int = TYPE_MISSION) -> tuple[int, str]:
    """Checks of a whole list: DO_JUMP targets exist; fence polygons are complete (p1 vertices in a
    row, the same p1 on each)."""
    n = len(items)
    if mission_type == TYPE_MISSION:
        for it in items:
            if it.command == DO_JUMP and not (0 <= int(it.param1) < n and int(it.param1) != it.seq):
                return MISSION_INVALID_PARAM1, f"item {it.seq}: DO_JUMP to item {int(it.param1)}, which does not exist"
    elif mission_type == TYPE_FENCE:
        k = 0
        while k < n:
            it = items[k]
            if it.command in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
                m = int(round(it.param1))
                poly = items[k:k + m]
                if len(poly) < m or any(p.command != it.command or int(round(p.param1)) != m for p in poly):
                    return MISSION_INVALID, f"fence item {it.seq}: polygon of {m} vertices is incomplete"
                k += m
            else:
                k += 1
    return MISSION_ACCEPTED, ""


class MissionStore:
    """The vehicle's mission: a list of items plus the current index (PX4's dataman, in memory).
    The fence and the rally points are stores of their own (``current`` unused there)."""

    def __init__(self, mission_type: int = TYPE_MISSION) -> None:
        self.mission_type = mission_type
        self.items: list[MissionItem] = []
        self.current = 0
        self.version = 0  # bumped on every change (the link announces MISSION_CURRENT / count)

    def __len__(self) -> int:
        return len(self.items)

    def replace(self, items: list[MissionItem]) -> None:
        self.items = [replace(it, seq=i, mission_type=self.mission_type) for i, it in enumerate(items)]
        self.current = 0
        self.version += 1

    def clear(self) -> None:
        self.replace([])

    def set_current(self, seq: int) -> bool:
        if 0 <= seq < len(self.items):
            self.current = seq
            self.version += 1
            return True
        return False


def is_home_placeholder(item: MissionItem, home_alt_amsl: float | None) -> bool:
    """MAVProxy / QGC WPL files put home at seq 0 (NAV_WAYPOINT, frame 0, ground altitude AMSL,
    often current=1). Flying to it would mean flying into the ground, so the navigator skips it.
    PX4 would fly it; SPEC says "item 0 may be home"."""
    if item.seq != 0 or item.command != NAV_WAYPOINT or item.frame not in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
        return False
    if item.x == 0 and item.y == 0:
        return True
    return home_alt_amsl is not None and abs(item.z - home_alt_amsl) < 2.0


# --- local projection: fc.geometry.LocalFrame (the estimator's, the simulator's) ---------------


def item_local_target(item: MissionItem, frame: LocalFrame, home_alt_amsl: float) -> tuple[float, float, float]:
    """NED target of a navigation item (x, y NaN when the item has no horizontal position)."""
    alt = item.z + home_alt_amsl if item.frame in RELATIVE_FRAMES else item.z
    if item.command == NAV_TAKEOFF or (item.command == NAV_LAND and item.x == 0 and item.y == 0):
        _, _, z = frame.to_local(frame.lat0, frame.lon0, alt)
        return math.nan, math.nan, z
    return frame.to_local(item.lat, item.lon, alt)
