"""Attitude helpers: quaternion / Euler conversions and the initial (coarse) alignment.

Conventions (fc.messages): the quaternion (q0, q1, q2, q3) = (w, x, y, z) rotates body FRD vectors
into NED, ``R = Rz(yaw) Ry(pitch) Rx(roll)``. The filter itself (Mahony with gyro bias, the
structure of PX4's attitude_estimator_q) is inlined in :class:`fc.estimation.estimator.Estimator`
for speed; this module holds what is not per-step.
"""
from __future__ import annotations

import math


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) -> unit quaternion (w, x, y, z), body -> NED."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(q0: float, q1: float, q2: float, q3: float) -> tuple[float, float, float]:
    """Unit quaternion body -> NED -> ZYX Euler (roll, pitch, yaw), rad."""
    s = 2.0 * (q0 * q2 - q1 * q3)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return (math.atan2(2.0 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3),
            math.asin(s),
            math.atan2(2.0 * (q1 * q2 + q0 * q3), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3))


def tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """Roll and pitch from a specific force in FRD at rest (about (0, 0, -g) when level).

    At rest f_b = R^T (0, 0, -g) = g (sin(theta), -sin(phi) cos(theta), -cos(phi) cos(theta)).
    """
    return math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))


def heading_from_mag(mx: float, my: float, mz: float, roll: float, pitch: float) -> float:
    """Tilt-compensated magnetic heading (rad, relative to magnetic north) from an FRD field.

    Levels the body field with roll and pitch (``Ry(pitch) Rx(roll) m_b = Rz(yaw)^T m_ned``) and
    uses only its horizontal direction, so the field's inclination (0.42 G down at mid latitude)
    and strength do not matter.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    hx = cp * mx + sp * (sr * my + cr * mz)
    hy = cr * my - sr * mz
    return math.atan2(-hy, hx)


def wrap_pi(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi
