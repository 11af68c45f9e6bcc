"""System parameters PX4 ground stations read (names, types and meaning as PX4's; INT32 where PX4
declares INT32, in PX4's bytewise encoding on the wire: fc/links/gcs/params.py).

MAV_SYS_ID and SYS_AUTOSTART are set at start (fc/cli.py) as PX4 SITL's start-up does, over any
stored value: MAV_SYS_ID = instance + 1, SYS_AUTOSTART = PX4's generic quadrotor airframe of the
believed geometry (4001 quad-X, 5001 quad-+). A change at run time takes effect at the next
start (PX4: after a reboot).
"""
from __future__ import annotations

from fc.params import ParamDef

AUTOSTART = {"x": 4001, "plus": 5001}  # PX4 ROMFS airframes 4001_quad_x, 5001_quad_+
SITL_ACCEL_ID, SITL_GYRO_ID, SITL_MAG_ID = 1310988, 1310988, 197388  # PX4 SITL's simulated device ids
_NO_FUNCTION = ("; this autopilot has no such function here (SITL: simulated, calibrated sensors; no RC "
                "receiver), so the value is only stored")


def _compat(name: str, default: float, lo: float, hi: float, doc: str, group: str, int32: bool = True,
            unit: str = "") -> ParamDef:
    """A PX4 parameter that QGroundControl's PX4 pages read unconditionally (a missing one pops up
    'Parameters are missing from firmware'), without a function in this autopilot."""
    return ParamDef(name, default, lo, hi, unit, doc + _NO_FUNCTION, type="INT32" if int32 else "FLOAT",
                    group=group)


_CAL = [_compat(f"CAL_{s}_ID", v, 0, 2 ** 31 - 1, f"Calibration: device id of {what}", "Sensor Calibration")
        for s, v, what in (("ACC0", SITL_ACCEL_ID, "accelerometer 0"), ("GYRO0", SITL_GYRO_ID, "gyroscope 0"),
                           ("MAG0", SITL_MAG_ID, "magnetometer 0"), ("MAG1", 0, "magnetometer 1"),
                           ("MAG2", 0, "magnetometer 2"), ("MAG3", 0, "magnetometer 3"))]
_CAL += [_compat(f"CAL_MAG{k}_ROT", -1, -1, 40, f"Calibration: rotation of magnetometer {k} (-1 internal)",
                 "Sensor Calibration") for k in range(4)]
_RC = [_compat(f"RC_MAP_{s}", 0, 0, 18, f"RC channel of {s.lower().replace('_', ' ')} (0: none)", "Radio Switches")
       for s in ("ROLL", "PITCH", "YAW", "THROTTLE", "FLAPS", "AUX1", "AUX2", "MODE_SW", "POSCTL_SW",
                 "LOITER_SW", "RETURN_SW")]
_RC += [_compat(f"COM_FLTMODE{k}", -1, -1, 100, f"Flight mode of slot {k} of the mode switch (-1: unassigned)",
                "Commander") for k in range(1, 7)]
_OTHER = [
    _compat("SENS_BOARD_ROT", 0, 0, 40, "Board rotation", "Sensors"),
    _compat("SENS_BOARD_X_OFF", 0.0, -90.0, 90.0, "Board roll offset", "Sensors", int32=False, unit="deg"),
    _compat("SENS_BOARD_Y_OFF", 0.0, -90.0, 90.0, "Board pitch offset", "Sensors", int32=False, unit="deg"),
    _compat("SENS_BOARD_Z_OFF", 0.0, -90.0, 90.0, "Board yaw offset", "Sensors", int32=False, unit="deg"),
    _compat("SENS_DPRES_OFF", 0.0, -1e6, 1e6, "Differential pressure sensor offset", "Sensor Calibration",
            int32=False),
    _compat("TRIG_MODE", 0, 0, 4, "Camera trigger mode (0: disabled)", "Camera trigger"),
    _compat("UAVCAN_ENABLE", 0, 0, 3, "UAVCAN mode (0: disabled)", "UAVCAN"),
    _compat("SYS_PARAM_VER", 1, 0, 2 ** 31 - 1, "Parameter version", "System"),
    _compat("BAT1_SOURCE", 0, -1, 2, "Battery 1 monitoring source (0: power module; here: the simulated "
            "battery of fc/battery.py)", "Battery Calibration"),
]

PARAMS: list[ParamDef] = [
    ParamDef("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system id of this vehicle (set from the instance: fc -i N "
             "gives N + 1; takes effect at the next start)", type="INT32", group="MAVLink"),
    ParamDef("SYS_AUTOSTART", 5001, 0, 9_999_999, "", "Auto-start airframe (PX4's generic quadrotors: 4001 "
             "quad-X, 5001 quad-+; set from the airframe's geometry at start)", type="INT32", group="System"),
    ParamDef("PD_GRIPPER_EN", 1, 0, 1, "", "Payload gripper enabled (HIL channel 8; QGroundControl shows its "
             "grab / release buttons when non-zero)", type="INT32", group="Payload Deliverer",
             values=((0, "Disabled"), (1, "Enabled"))),
    ParamDef("COM_RC_IN_MODE", 3, 0, 4, "", "Manual control input: 0 RC only, 1 MAVLink (MANUAL_CONTROL) only, "
             "2 RC and MAVLink with fallback, 3 RC or MAVLink, the first kept, 4 none (PX4's)", type="INT32",
             group="Commander"),
    ParamDef("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "Manual control loss: no MANUAL_CONTROL for this long while "
             "a manual mode flies it triggers NAV_RCL_ACT (PX4's)", group="Commander"),
    ParamDef("NAV_RCL_ACT", 2, 0, 3, "", "Manual control loss action: 0 disabled, 1 HOLD, 2 RTL, 3 LAND "
             "(PX4's values; its 5 terminate and 6 disarm are not offered)", type="INT32", group="Commander"),
    ParamDef("COM_LOW_BAT_ACT", 0, 0, 3, "", "Low battery action: 0 warning, 2 LAND at critical, 3 RTL at "
             "critical and LAND at emergency (PX4's values)", type="INT32", group="Commander"),
    *_CAL, *_RC, *_OTHER,
]
