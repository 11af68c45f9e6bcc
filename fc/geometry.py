"""One home for the geometry and physical constants of the fc, the simulator and the tools.

Pure math on plain floats, standard library only (cheap to import: ``mavlink_tools`` uses it).

Conventions (SPEC, PX4):

* world frame NED (x north, y east, z down, metres), body frame FRD (x forward, y right, z down);
* attitude quaternion ``(w, x, y, z)``, unit, rotating body FRD vectors into NED:
  ``v_ned = R(q) v_frd`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX Euler angles, radians);
* angles in radians unless a name says ``_deg``; geodetic latitude / longitude in degrees,
  altitude in metres AMSL.

Contents: constants (:data:`G`, :data:`G0`, :data:`EARTH_RADIUS_M`, :data:`DEFAULT_ORIGIN`);
angle wraps (:func:`wrap_pi`, :func:`wrap_180`); rotations (:func:`quat_from_euler`,
:func:`euler_from_quat`, :func:`body_to_ned`, :func:`ned_to_body`, :func:`tilt_from_quat`,
:func:`tilt_from_accel`, :func:`heading_from_mag`, :func:`roll_pitch_from_accel`); the one
geodetic <-> local NED projection (:func:`ned_from_geodetic`, :func:`geodetic_from_ned`,
:class:`LocalFrame`).

Hot loops (the estimator's and the controllers' per-step code, the simulator's sensor models) keep
inlined copies of a few of these formulas for speed; each such copy names the function here and a
test checks that both agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

# -- constants -----------------------------------------------------------------------------------
G = 9.8
"""Gravity used by the dynamics, the estimator and the controllers, m/s^2: the paper's Table I
value. Kept at 9.8 on purpose (changing it would change every flight)."""

G0 = 9.80665
"""Standard gravity, m/s^2 (ISO 80000): unit conversions only -- an IMU range in g, a
MAVLink acceleration in mG (HIL_STATE_QUATERNION), the ISA barometric formula."""

EARTH_RADIUS_M = 6378137.0
"""WGS84 semi-major axis (equatorial radius), m: the radius of the flat-earth projection."""

DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (lat deg, lon deg, alt m AMSL): where a simulator without its own home
puts the local NED origin."""

PI = math.pi
TWO_PI = 2.0 * math.pi
_remainder = math.remainder


# -- angle wraps ---------------------------------------------------------------------------------
def wrap_pi(a: float) -> float:
    """An angle (rad) wrapped to (-pi, pi], the range of atan2. Exact for every finite input
    (IEEE remainder: one C call, no rounding); NaN and +-inf give NaN."""
    try:
        r = _remainder(a, TWO_PI)
    except ValueError:  # +-inf
        return math.nan
    return PI if r == -PI else r


def wrap_180(d: float) -> float:
    """An angle in degrees (a longitude or a longitude difference) wrapped to (-180, 180]. Exact;
    NaN and +-inf give NaN."""
    try:
        r = _remainder(d, 360.0)
    except ValueError:
        return math.nan
    return 180.0 if r == -180.0 else r


# -- rotations -----------------------------------------------------------------------------------
def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) -> unit quaternion (w, x, y, z), body FRD -> NED."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z), body FRD -> NED -> ZYX Euler (roll, pitch, yaw), rad; roll and yaw
    in [-pi, pi] (atan2), pitch in [-pi/2, pi/2]. From the rotation matrix as PX4's
    ``matrix::Euler(Dcm(q))``, the diagonal written ``w^2 + x^2 - y^2 - z^2`` etc. (roll and yaw
    then do not depend on the quaternion's norm)."""
    s = 2.0 * (w * y - x * z)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return (math.atan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z),
            math.asin(s),
            math.atan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z))


def body_to_ned(w: float, x: float, y: float, z: float,
                vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """A body FRD vector rotated into NED by the unit quaternion (w, x, y, z): ``R(q) v``."""
    return ((w * w + x * x - y * y - z * z) * vx + 2.0 * (x * y - w * z) * vy + 2.0 * (x * z + w * y) * vz,
            2.0 * (x * y + w * z) * vx + (w * w - x * x + y * y - z * z) * vy + 2.0 * (y * z - w * x) * vz,
            2.0 * (x * z - w * y) * vx + 2.0 * (y * z + w * x) * vy + (w * w - x * x - y * y + z * z) * vz)


def ned_to_body(w: float, x: float, y: float, z: float,
                vn: float, ve: float, vd: float) -> tuple[float, float, float]:
    """A NED vector expressed in the body FRD frame of the unit quaternion (w, x, y, z): ``R(q)^T v``."""
    return ((w * w + x * x - y * y - z * z) * vn + 2.0 * (x * y + w * z) * ve + 2.0 * (x * z - w * y) * vd,
            2.0 * (x * y - w * z) * vn + (w * w - x * x + y * y - z * z) * ve + 2.0 * (y * z + w * x) * vd,
            2.0 * (x * z + w * y) * vn + 2.0 * (y * z - w * x) * ve + (w * w - x * x - y * y + z * z) * vd)


def tilt_from_quat(w: float, x: float, y: float, z: float) -> float:
    """Tilt angle (rad, 0..pi): the angle between the body z axis and NED down, i.e.
    ``acos(cos(roll) cos(pitch))``, computed as ``2 atan2(|(x, y)|, |(w, z)|)`` (accurate for small
    tilts, any quaternion norm)."""
    return 2.0 * math.atan2(math.sqrt(x * x + y * y), math.sqrt(w * w + z * z))


def tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """(roll, pitch), rad, from a specific force in FRD (m/s^2) at rest, about (0, 0, -g) when level.

    At rest f_b = R^T (0, 0, -g) = g (sin(theta), -sin(phi) cos(theta), -cos(phi) cos(theta)).
    """
    return math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))


def heading_from_mag(mx: float, my: float, mz: float, roll: float, pitch: float) -> float:
    """Tilt-compensated magnetic heading (rad in [-pi, pi], from magnetic north) of a body FRD
    field (any unit) at the given roll and pitch (rad).

    Levels the body field with roll and pitch (``Ry(pitch) Rx(roll) m_b = Rz(yaw)^T m_ned``) and
    uses only its horizontal direction, so the field's inclination and strength do not matter.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    hx = cp * mx + sp * (sr * my + cr * mz)
    hy = cr * my - sr * mz
    return math.atan2(-hy, hx)


def roll_pitch_from_accel(ax: float, ay: float, gz: float, yaw: float) -> tuple[float, float]:
    """(roll, pitch), rad, that point the thrust (along -z body) so that it gives the horizontal
    NED acceleration (ax, ay) m/s^2 with the vertical specific force ``gz`` = g - a_down (> 0; g in
    hover) at heading ``yaw`` (rad). Exact for ZYX Euler angles: with the acceleration in the
    heading frame ``ax_h = cos(psi) ax + sin(psi) ay``, ``ay_h = -sin(psi) ax + cos(psi) ay``::

        ax_h = -(U1/m) sin(theta) cos(phi),  ay_h = (U1/m) sin(phi),  gz = (U1/m) cos(theta) cos(phi)
        =>  pitch = atan(-ax_h / gz),   roll = atan(ay_h cos(pitch) / gz)

    No limit is applied here (the controllers limit the tilt first: fc.control.position)."""
    c = math.cos(yaw)
    s = math.sin(yaw)
    axh = c * ax + s * ay
    ayh = c * ay - s * ax
    pitch = math.atan(-axh / gz)
    return math.atan(ayh * math.cos(pitch) / gz), pitch


# -- geodetic <-> local NED ----------------------------------------------------------------------
# Flat earth on the WGS84 equatorial radius R about an origin (lat0, lon0, alt0):
#     north = (lat - lat0) [rad] R,   east = wrap(lon - lon0) [rad] R cos(lat0),   down = alt0 - alt
# Over a flying field (< 1 km) it differs from the ellipsoid's local radii by < 1 % in scale and
# from PX4's azimuthal-equidistant map projection by millimetres. Longitude differences are wrapped
# to (-180, 180] (the antimeridian is crossed like any other meridian); the east scale has no
# meaning at a pole (cos(lat0) = 0), where east offsets are dropped.
_COS_MIN = 1e-9  # cos(lat0) below this (within 2e-4 m of a pole): no east axis


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float,
                      lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """(north, east, down), m, of the point (lat deg, lon deg, alt m AMSL) relative to the origin
    (lat0, lon0, alt0)."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(wrap_180(lon_deg - lon0_deg)) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return n, e, alt0_m - alt_m


def geodetic_from_ned(north: float, east: float, down: float,
                      lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """Inverse of :func:`ned_from_geodetic`: (lat deg, lon deg in (-180, 180], alt m AMSL) of the
    NED point (m) relative to the origin (lat0, lon0, alt0)."""
    lat = lat0_deg + math.degrees(north / EARTH_RADIUS_M)
    c = math.cos(math.radians(lat0_deg))
    lon = lon0_deg + (math.degrees(east / (EARTH_RADIUS_M * c)) if c > _COS_MIN else 0.0)
    return lat, wrap_180(lon), alt0_m - down


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """A local NED frame about a geodetic origin, with the projection of this module: WGS84
    lat/lon degrees and AMSL metres <-> NED metres. The estimator's origin, the mission's frame
    and the simulator's home all use it, so the fc undoes the simulated GPS exactly."""

    lat0: float  # deg
    lon0: float  # deg
    alt0: float  # m AMSL of the local z = 0

    def to_local(self, lat: float, lon: float, alt_amsl: float) -> tuple[float, float, float]:
        """(north, east, down), m, of (lat deg, lon deg, alt m AMSL)."""
        return ned_from_geodetic(lat, lon, alt_amsl, self.lat0, self.lon0, self.alt0)

    def to_global(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of the NED point (x, y, z), m."""
        return geodetic_from_ned(x, y, z, self.lat0, self.lon0, self.alt0)


__all__ = [
    "G", "G0", "EARTH_RADIUS_M", "DEFAULT_ORIGIN", "PI", "TWO_PI",
    "wrap_pi", "wrap_180",
    "quat_from_euler", "euler_from_quat", "body_to_ned", "ned_to_body", "tilt_from_quat",
    "tilt_from_accel", "heading_from_mag", "roll_pitch_from_accel",
    "ned_from_geodetic", "geodetic_from_ned", "LocalFrame",
]
