"""Geodetic <-> local NED around an origin: flat earth on the WGS84 equatorial radius.

    north = (lat - lat0) [rad] * R
    east  = (lon - lon0) [rad] * R * cos(lat0)
    down  = alt0 - alt

with R = 6378137 m (WGS84 semi-major axis). This is the projection ``sim_bridge.sensors`` uses to
make HIL_GPS from its NED truth, so the estimator undoes it exactly; over a flying field (< 1 km)
it differs from the ellipsoid's local radii by < 1 % in scale and from PX4's azimuthal-equidistant
map projection by millimetres. Longitude differences are wrapped to (-180, 180] degrees.
"""
from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0  # WGS84 equatorial radius, m (same constant as sim_bridge.sensors)


def _wrap_deg(d: float) -> float:
    if d > 180.0:
        d -= 360.0
    elif d <= -180.0:
        d += 360.0
    return d


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float,
                      lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """(north, east, down) in metres of a point relative to the origin (lat0, lon0, alt0)."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(_wrap_deg(lon_deg - lon0_deg)) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return n, e, alt0_m - alt_m


def geodetic_from_ned(north: float, east: float, down: float,
                      lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """Inverse of :func:`ned_from_geodetic`: (lat_deg, lon_deg, alt_m AMSL)."""
    lat = lat0_deg + math.degrees(north / EARTH_RADIUS_M)
    c = math.cos(math.radians(lat0_deg))
    lon = lon0_deg + (math.degrees(east / (EARTH_RADIUS_M * c)) if c > 1e-9 else 0.0)
    return lat, _wrap_deg(lon), alt0_m - down
