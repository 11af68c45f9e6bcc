"""Manual control: stick input (MANUAL_CONTROL) -> setpoints, as PX4's flight tasks read sticks.

Pure functions and the parameters; the navigator (fc/navigator.py) calls them in POSCTL and
ALTCTL, the commander (fc/commander.py) validates MANUAL_CONTROL into a
:class:`fc.messages.ManualControl`.

MANUAL_CONTROL as PX4 reads it (mavlink_receiver.cpp, handle_message_manual_control):
``x`` pitch stick (forward +), ``y`` roll stick (right +), ``r`` yaw stick (clockwise +), each
/ 1000 to [-1, 1]; ``z`` throttle 0..1000, zero-centred as ``z / 500 - 1`` (500 = centre = hold
altitude). INT16_MAX on an axis means "axis not used" (MAVLink): centre.

Stick shaping (PX4's ``math::expo_deadzone`` with MPC_HOLD_DZ and the MPC_*_EXPO parameters):
``deadzone(x, dz) = sign(x) (|x| - dz) / (1 - dz)`` outside the dead zone, 0 inside;
``expo(x, e) = (1 - e) x + e x^3`` (x clamped to [-1, 1]).

* POSCTL (FlightTaskManualPosition): horizontal velocity = the (pitch, roll) sticks shaped, as a
  vector limited to 1, times MPC_VEL_MANUAL, in the heading frame (forward, right) rotated to NED;
  vertical velocity = -throttle shaped x MPC_Z_VEL_MAX_UP (up) or MPC_Z_VEL_MAX_DN (down); yaw rate
  = yaw stick shaped x MPC_MAN_Y_MAX. Sticks centred: velocity 0, i.e. brake and hold the position.
* ALTCTL (FlightTaskManualAltitude / StickTiltXY): the (pitch, roll) sticks, as a vector limited
  to 1, are a horizontal acceleration ``g tan(MPC_MAN_TILT_MAX)`` x stick in the heading frame,
  flown as the tilt that produces it (so a full stick is exactly MPC_MAN_TILT_MAX of tilt, in the
  stick's direction); vertical and yaw as in POSCTL. The horizontal position is not held.
"""
from __future__ import annotations

import math

from fc.geometry import G
from fc.params import ParamDef

INT16_MAX = 32767
STICK_MAX = 1000  # MANUAL_CONTROL x, y, r range +-1000; z 0..1000 (PX4), -1000..1000 accepted and clamped

PARAMS: list[ParamDef] = [
    ParamDef("MPC_VEL_MANUAL", 2.0, 0.2, 20.0, "m/s",
             "POSCTL: horizontal speed at full stick (PX4 default 10 m/s; 2 m/s for this 0.5 kg vehicle)",
             group="Multicopter Position Control"),
    ParamDef("MPC_MAN_TILT_MAX", 35.0, 5.0, 70.0, "deg", "ALTCTL: tilt at full stick (PX4's default)",
             group="Multicopter Position Control"),
    ParamDef("MPC_MAN_Y_MAX", 45.0, 5.0, 400.0, "deg/s",
             "POSCTL / ALTCTL: yaw rate at full stick (PX4 150 deg/s; the reference's MPC_YAWRAUTO_MAX caps it)",
             group="Multicopter Position Control"),
    ParamDef("MPC_HOLD_DZ", 0.1, 0.0, 1.0, "", "Stick dead zone of POSCTL / ALTCTL (PX4's default)",
             group="Multicopter Position Control"),
    ParamDef("MPC_XY_MAN_EXPO", 0.6, 0.0, 1.0, "", "Expo of the horizontal sticks in POSCTL (PX4's default)",
             group="Multicopter Position Control"),
    ParamDef("MPC_Z_MAN_EXPO", 0.6, 0.0, 1.0, "", "Expo of the throttle stick in POSCTL / ALTCTL (PX4's default)",
             group="Multicopter Position Control"),
    ParamDef("MPC_YAW_EXPO", 0.6, 0.0, 1.0, "", "Expo of the yaw stick in POSCTL / ALTCTL (PX4's default)",
             group="Multicopter Position Control"),
]


def deadzone(x: float, dz: float) -> float:
    """PX4's math::deadzone: 0 within +-dz, then linear to +-1 at +-1."""
    x = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
    if dz >= 1.0 or -dz <= x <= dz:
        return 0.0
    return (x - dz) / (1.0 - dz) if x > 0.0 else (x + dz) / (1.0 - dz)


def expo(x: float, e: float) -> float:
    """PX4's math::expo: (1 - e) x + e x^3, x clamped to [-1, 1], e to [0, 1]."""
    x = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
    e = 0.0 if e < 0.0 else (1.0 if e > 1.0 else e)
    return (1.0 - e) * x + e * x * x * x


def expo_deadzone(x: float, e: float, dz: float) -> float:
    return expo(deadzone(x, dz), e)


def stick_from_mavlink(v: int, throttle: bool = False) -> float:
    """One MANUAL_CONTROL axis to PX4's normalised stick: x, y, r / 1000; z (throttle) 0..1000 to
    [-1, 1] zero-centred (z / 500 - 1). INT16_MAX (axis not used): centre. Values must already be
    within +-STICK_MAX (the commander refuses others)."""
    if v == INT16_MAX:
        return 0.0
    if throttle:
        z = v / STICK_MAX
        z = 0.0 if z < 0.0 else (1.0 if z > 1.0 else z)
        return 2.0 * z - 1.0
    return v / STICK_MAX


def _limit_vector(a: float, b: float) -> tuple[float, float]:
    n2 = a * a + b * b
    if n2 > 1.0:
        n = math.sqrt(n2)
        return a / n, b / n
    return a, b


def position_velocity(pitch: float, roll: float, throttle: float, yaw_stick: float, heading: float,
                      v_max: float, vz_up: float, vz_dn: float, yaw_rate_max: float, dz: float,
                      e_xy: float, e_z: float, e_yaw: float) -> tuple[float, float, float, float]:
    """POSCTL: (vx, vy, vz NED m/s, yaw rate rad/s) from the sticks (PX4 normalised) and the heading
    (rad). ``yaw_rate_max`` rad/s."""
    f, r = _limit_vector(expo_deadzone(pitch, e_xy, dz), expo_deadzone(roll, e_xy, dz))
    c, s = math.cos(heading), math.sin(heading)
    vf, vr = f * v_max, r * v_max
    t = expo_deadzone(throttle, e_z, dz)
    vz = -t * (vz_up if t > 0.0 else vz_dn)
    return c * vf - s * vr, s * vf + c * vr, vz, expo_deadzone(yaw_stick, e_yaw, dz) * yaw_rate_max


def altitude_tilt(pitch: float, roll: float, tilt_max: float) -> tuple[float, float]:
    """ALTCTL: (roll, pitch) set-points, rad FRD Euler, from the (pitch, roll) sticks: the stick
    vector (limited to 1) is the horizontal acceleration ``g tan(tilt_max) stick`` in the heading
    frame (forward, right), flown as the attitude that produces it at 1 g vertical:
    pitch = atan(-a_f / g), roll = atan(a_r cos(pitch) / g) (docs/CONTROL.md, Frames). A full
    stick is exactly ``tilt_max`` of tilt in the stick's direction; forward stick noses down."""
    f, r = _limit_vector(pitch, roll)
    k = math.tan(tilt_max)
    af, ar = f * k * G, r * k * G
    p = math.atan(-af / G)
    return math.atan(ar * math.cos(p) / G), p


def vertical_velocity(throttle: float, vz_up: float, vz_dn: float, dz: float, e_z: float) -> float:
    """NED m/s from the zero-centred throttle stick (up: negative)."""
    t = expo_deadzone(throttle, e_z, dz)
    return -t * (vz_up if t > 0.0 else vz_dn)
