"""PX4's flight modes and the MAVLink enums the commander and the ground-station link share.

The values come from pymavlink's common dialect where MAVLink defines them (MAV_RESULT,
MAV_SEVERITY, MAV_STATE, MAV_LANDED_STATE); PX4's custom_mode layout (``main << 16 | sub << 24``,
``px4_custom_mode.h``) is not part of MAVLink and is written here once. Cheap to import (no fc
modules): ground-station tools use it to name modes.
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as _ml

# MAV_RESULT
ACCEPTED = _ml.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = _ml.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = _ml.MAV_RESULT_DENIED
UNSUPPORTED = _ml.MAV_RESULT_UNSUPPORTED
FAILED = _ml.MAV_RESULT_FAILED
# MAV_SEVERITY
SEV_CRITICAL = _ml.MAV_SEVERITY_CRITICAL
SEV_ERROR = _ml.MAV_SEVERITY_ERROR
SEV_WARNING = _ml.MAV_SEVERITY_WARNING
SEV_NOTICE = _ml.MAV_SEVERITY_NOTICE
SEV_INFO = _ml.MAV_SEVERITY_INFO
# MAV_STATE
STATE_STANDBY = _ml.MAV_STATE_STANDBY
STATE_ACTIVE = _ml.MAV_STATE_ACTIVE
STATE_CRITICAL = _ml.MAV_STATE_CRITICAL
# MAV_LANDED_STATE
LANDED_ON_GROUND = _ml.MAV_LANDED_STATE_ON_GROUND
LANDED_IN_AIR = _ml.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF = _ml.MAV_LANDED_STATE_TAKEOFF
LANDED_LANDING = _ml.MAV_LANDED_STATE_LANDING

# PX4 custom main modes (px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_*) and AUTO sub modes
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
MAIN_RATTITUDE = 8
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

MODES = {  # name -> (main, sub)
    "HOLD": (MAIN_AUTO, SUB_LOITER),
    "TAKEOFF": (MAIN_AUTO, SUB_TAKEOFF),
    "LAND": (MAIN_AUTO, SUB_LAND),
    "MISSION": (MAIN_AUTO, SUB_MISSION),
    "RTL": (MAIN_AUTO, SUB_RTL),
    "OFFBOARD": (MAIN_OFFBOARD, 0),
    "POSCTL": (MAIN_POSCTL, 0),
    "ALTCTL": (MAIN_ALTCTL, 0),
}
MANUAL_MODES = ("POSCTL", "ALTCTL")  # flown on sticks (MANUAL_CONTROL): the manual-control loss failsafe applies
MODE_BY_NUMBER = {v: k for k, v in MODES.items()}
MODE_ALIASES = {"LOITER": "HOLD", "AUTO.LOITER": "HOLD", "AUTO.TAKEOFF": "TAKEOFF", "AUTO.LAND": "LAND",
                "AUTO.MISSION": "MISSION", "AUTO.RTL": "RTL", "AUTO": "MISSION", "POSITION": "POSCTL",
                "ALTITUDE": "ALTCTL"}
UNSUPPORTED_NAMES = {MAIN_MANUAL: "MANUAL", MAIN_ACRO: "ACRO", MAIN_STABILIZED: "STABILIZED",
                     MAIN_RATTITUDE: "RATTITUDE"}


def custom_mode_of(main: int, sub: int) -> int:
    """PX4's HEARTBEAT.custom_mode of (main, sub)."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def mode_name(main: int, sub: int) -> str:
    return MODE_BY_NUMBER.get((main, sub), f"{main}/{sub}")


def parse_mode_name(name: str) -> tuple[int, int] | None:
    """(main, sub) of a mode name or alias ('hold', 'AUTO.RTL', ...), None if unknown."""
    n = name.strip().upper()
    n = MODE_ALIASES.get(n, n)
    return MODES.get(n)


def mode_of_custom(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
