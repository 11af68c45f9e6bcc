"""Mission items, their validation, the on-board mission store and the local <-> global projection.

No I/O. Items are kept exactly as MISSION_ITEM_INT carries them (x, y in degE7 for global frames)
so a download returns what was uploaded. The GCS link does the protocol; the navigator flies
:class:`MissionStore` items through :func:`to_local`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from fc.geometry import LocalFrame

# MAV_CMD
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178
DO_SET_HOME = 179
DO_GRIPPER = 211

NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF}
DO_COMMANDS = {DO_CHANGE_SPEED, DO_GRIPPER}
SUPPORTED_COMMANDS = NAV_COMMANDS | DO_COMMANDS

COMMAND_NAMES = {
    NAV_WAYPOINT: "WAYPOINT", NAV_LOITER_TIME: "LOITER_TIME", NAV_LAND: "LAND", NAV_TAKEOFF: "TAKEOFF",
    DO_CHANGE_SPEED: "CHANGE_SPEED", DO_GRIPPER: "GRIPPER",
}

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


def validate_item(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason). MISSION_ACCEPTED and '' when the navigator can fly it."""
    if item.command not in SUPPORTED_COMMANDS:
        return MISSION_UNSUPPORTED, f"item {item.seq}: command {item.command} not supported"
    if item.command in DO_COMMANDS:
        if item.command == DO_CHANGE_SPEED:
            if not math.isfinite(item.param2):
                return MISSION_INVALID_PARAM2, f"item {item.seq}: DO_CHANGE_SPEED speed (p2) is not a number"
        elif item.command == DO_GRIPPER:
            if not math.isfinite(item.param2) or int(item.param2) not in (0, 1):
                return MISSION_INVALID_PARAM2, f"item {item.seq}: DO_GRIPPER action (p2) must be 0 release or 1 grab"
        return MISSION_ACCEPTED, ""
    # navigation items need a position frame
    if item.frame not in GLOBAL_FRAMES:
        return MISSION_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame} not supported (use 0, 3 or 6)"
    if not math.isfinite(item.z):
        return MISSION_INVALID_PARAM7, f"item {item.seq}: altitude is not a number"
    if item.command == NAV_TAKEOFF:
        # lat/lon are not used (vertical take-off at the current position)
        return MISSION_ACCEPTED, ""
    if item.command == NAV_LAND and item.x == 0 and item.y == 0:
        return MISSION_ACCEPTED, ""  # land at the current position
    if not (-900000000 <= item.x <= 900000000):
        return MISSION_INVALID_PARAM5_X, f"item {item.seq}: latitude out of range"
    if not (-1800000000 <= item.y <= 1800000000):
        return MISSION_INVALID_PARAM6_Y, f"item {item.seq}: longitude out of range"
    if item.command == NAV_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0):
        return MISSION_INVALID_PARAM1, f"item {item.seq}: LOITER_TIME time (p1) must be >= 0 s"
    if item.command == NAV_WAYPOINT and math.isfinite(item.param1) and item.param1 < 0:
        return MISSION_INVALID_PARAM1, f"item {item.seq}: WAYPOINT hold time (p1) must be >= 0 s"
    return MISSION_ACCEPTED, ""


class MissionStore:
    """The vehicle's mission: a list of items plus the current index (PX4's dataman, in memory)."""

    def __init__(self) -> None:
        self.items: list[MissionItem] = []
        self.current = 0
        self.version = 0  # bumped on every change (the link announces MISSION_CURRENT / count)

    def __len__(self) -> int:
        return len(self.items)

    def replace(self, items: list[MissionItem]) -> None:
        self.items = [replace(it, seq=i) for i, it in enumerate(items)]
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
