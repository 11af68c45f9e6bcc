"""Horizontal position loop pieces shared by the ASMC and the PID baseline.

Desired NED acceleration -> roll / pitch set-points: :func:`fc.geometry.roll_pitch_from_accel`
(exact for ZYX Euler angles, thrust along -z body, ``gz`` the commanded vertical specific force
g - az_ned; pitch up = nose up accelerates toward -x; roll right accelerates toward +y), after the
limits below. The ASMC and the PID inline this (tests/test_control.py checks that they agree).
The tilt limit MPC_TILTMAX_AIR is applied to the acceleration vector before the conversion: the
total tilt satisfies ``tan(tilt) = |a_h| / gz``, so ``|a_h|`` is scaled down to
``gz tan(tilt_max)``, keeping its direction (vertical control has priority, as in PX4).
"""
from __future__ import annotations

import math

from fc.geometry import G, roll_pitch_from_accel
from fc.params import ParamDef

_sqrt = math.sqrt
GZ_MIN = 0.3 * G  # specific force used for the tilt conversion never drops below this

PARAMS = [
    ParamDef("MPC_XY_P", 0.95, 0.0, 5.0, "1/s", "horizontal position gain: v_sp = v_ref + P (p_ref - p)"),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, 0.0, 15.0, "1/s", "horizontal velocity gain: a_sp = a_ref + P (v_sp - v) + ..."),
    ParamDef("MPC_TILTMAX_AIR", 35.0, 5.0, 70.0, "deg", "maximum tilt commanded in flight"),
    ParamDef("ASMC_XY_VEL_D", 0.0, 0.0, 2.0, "",
             "ASMC: horizontal velocity-derivative damping gain (as PX4's MPC_XY_VEL_D_ACC; 0 = none, as the paper)"),
    ParamDef("ASMC_XY_VEL_I", 0.4, 0.0, 10.0, "1/s^2",
             "ASMC: horizontal velocity integral gain (anti-windup against the tilt limit; 0 = none, as the paper)"),
]


def accel_to_attitude(ax: float, ay: float, gz: float, yaw: float, tan_tilt: float) -> tuple[float, float, bool]:
    """(roll_d, pitch_d, tilt_limited), rad, for a desired NED horizontal acceleration (ax, ay)
    m/s^2 with the vertical specific force gz (m/s^2, at least GZ_MIN) at heading ``yaw`` (rad),
    the acceleration limited to a tilt of atan(tan_tilt) first."""
    if gz < GZ_MIN:
        gz = GZ_MIN
    lim = gz * tan_tilt
    n2 = ax * ax + ay * ay
    limited = n2 > lim * lim
    if limited:
        f = lim / _sqrt(n2)
        ax *= f
        ay *= f
    roll, pitch = roll_pitch_from_accel(ax, ay, gz, yaw)
    return roll, pitch, limited
