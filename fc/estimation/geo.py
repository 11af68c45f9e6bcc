"""Deprecated: the projection lives in :mod:`fc.geometry` (ned_from_geodetic, geodetic_from_ned,
LocalFrame). Kept only for ``fc/mission.py`` until it imports fc.geometry; delete it then."""
from fc.geometry import EARTH_RADIUS_M, geodetic_from_ned, ned_from_geodetic

__all__ = ["EARTH_RADIUS_M", "geodetic_from_ned", "ned_from_geodetic"]
