"""Geofence and rally points (MAVLink mission types 1 and 2), PX4's semantics
(src/modules/navigator/geofence.cpp):

* the vehicle is inside the fence when it is inside at least one inclusion zone (if there is any)
  and outside every exclusion zone; zones are polygons (NAV_FENCE_POLYGON_VERTEX_INCLUSION /
  EXCLUSION, p1 = the polygon's vertex count, the vertices in a row) and circles
  (NAV_FENCE_CIRCLE_INCLUSION / EXCLUSION, p1 = radius, m);
* GF_MAX_HOR_DIST / GF_MAX_VER_DIST (horizontal distance from home, altitude above home; 0 = off)
  are breaches too;
* on a breach in the air: GF_ACTION 0 none, 1 warning, 2 HOLD, 3 RTL, 4 terminate (here: LAND --
  this SITL has no flight termination), 5 LAND, with a STATUSTEXT.

Zones are kept as uploaded (lat/lon) and projected into the estimator's local frame when the frame
is known (re-projected if the origin moves). No I/O; checked by the commander at FENCE_CHECK_S.
"""
from __future__ import annotations

import math

from fc import mission as M
from fc.geometry import LocalFrame

FENCE_CHECK_S = 0.1  # s of simulated time between checks (PX4: 200 ms)
GF_NONE, GF_WARN, GF_HOLD, GF_RETURN, GF_TERMINATE, GF_LAND = 0, 1, 2, 3, 4, 5


def point_in_polygon(x: float, y: float, poly: list[tuple[float, float]]) -> bool:
    """Even-odd rule (ray casting) for a point and a simple polygon of local (x, y) vertices."""
    inside = False
    n = len(poly)
    j = n - 1
    for i in range(n):
        xi, yi = poly[i]
        xj, yj = poly[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


class Geofence:
    """The uploaded fence (a MissionStore of mission_type 1), checkable in local NED."""

    def __init__(self, store: M.MissionStore):
        self.store = store
        self._version = -1
        self._frame: LocalFrame | None = None
        self._polys: list[tuple[bool, list[tuple[float, float]]]] = []  # (inclusion, vertices)
        self._circles: list[tuple[bool, float, float, float]] = []  # (inclusion, x, y, r)

    @property
    def empty(self) -> bool:
        return not self.store.items

    def _project(self, frame: LocalFrame) -> None:
        if self._version == self.store.version and self._frame == frame:
            return
        self._version, self._frame = self.store.version, frame
        self._polys, self._circles = [], []
        items = self.store.items
        k = 0
        while k < len(items):
            it = items[k]
            if it.command in (M.FENCE_POLYGON_INCLUSION, M.FENCE_POLYGON_EXCLUSION):
                m = int(round(it.param1))
                verts = [frame.to_local(p.lat, p.lon, frame.alt0)[:2] for p in items[k:k + m]]
                self._polys.append((it.command == M.FENCE_POLYGON_INCLUSION, verts))
                k += m
                continue
            if it.command in (M.FENCE_CIRCLE_INCLUSION, M.FENCE_CIRCLE_EXCLUSION):
                x, y, _ = frame.to_local(it.lat, it.lon, frame.alt0)
                self._circles.append((it.command == M.FENCE_CIRCLE_INCLUSION, x, y, it.param1))
            k += 1

    def violation(self, frame: LocalFrame | None, x: float, y: float) -> str:
        """'' if the local point (x, y) is inside the fence (or there is no fence / no frame yet),
        else which zone it breaks."""
        if not self.store.items or frame is None:
            return ""
        self._project(frame)
        had_inclusion = inside_inclusion = False
        for inclusion, verts in self._polys:
            inside = point_in_polygon(x, y, verts)
            if inclusion:
                had_inclusion = True
                inside_inclusion = inside_inclusion or inside
            elif inside:
                return "inside an exclusion polygon"
        for inclusion, cx, cy, r in self._circles:
            inside = math.hypot(x - cx, y - cy) <= r
            if inclusion:
                had_inclusion = True
                inside_inclusion = inside_inclusion or inside
            elif inside:
                return "inside an exclusion circle"
        if had_inclusion and not inside_inclusion:
            return "outside the inclusion fence"
        return ""


def rally_points(store: M.MissionStore, frame: LocalFrame | None, home_alt_amsl: float) -> list[tuple]:
    """The rally points as local NED (x, y, z); frame 3 / 6 altitudes are relative to home."""
    if frame is None:
        return []
    out = []
    for it in store.items:
        alt = it.z + home_alt_amsl if it.frame in M.RELATIVE_FRAMES else it.z
        out.append(frame.to_local(it.lat, it.lon, alt))
    return out
