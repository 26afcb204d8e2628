"""A small real collision checker for the trajectory tests (shapely 2, vectorised).

Obstacles are polygons extruded over [z_lo_m, z_hi_m] (default: all altitudes). A point is
free when its safety sphere of radius r touches no obstacle: horizontally outside the polygon
buffered by r, or vertically more than r outside the z-range. A straight segment is free when
the line does not meet a buffered polygon whose z-range (widened by r) overlaps the segment's
(conservative for sloped segments). It implements `planning.protocols.CollisionChecker`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from planning.protocols import CheckerStatistics


class ShapelyChecker:
    """`CollisionChecker` over extruded polygons; counts its queries."""

    def __init__(self, polygons: Sequence[shapely.Polygon], radius_m: float,
                 z_ranges_m: Sequence[tuple[float, float]] | None = None) -> None:
        self.radius_m = float(radius_m)
        self._zone = [shapely.buffer(p, self.radius_m, quad_segs=32) for p in polygons]
        for z in self._zone:
            shapely.prepare(z)
        zr = z_ranges_m or [(-np.inf, np.inf)] * len(polygons)
        self._z = [(lo - self.radius_m, hi + self.radius_m) for lo, hi in zr]
        self._points = 0
        self._segments = 0

    def points_free(self, xyz: np.ndarray, t_s: np.ndarray | None = None) -> np.ndarray:
        p = np.asarray(xyz, float).reshape(-1, 3)
        self._points += len(p)
        free = np.ones(len(p), bool)
        pts = shapely.points(p[:, 0], p[:, 1])
        for zone, (lo, hi) in zip(self._zone, self._z, strict=True):
            in_z = (p[:, 2] >= lo) & (p[:, 2] <= hi)
            if in_z.any():
                free[in_z] &= ~shapely.intersects(zone, pts[in_z])
        return free

    def segments_free(self, a_xyz: np.ndarray, b_xyz: np.ndarray,
                      t0_s: np.ndarray | None = None,
                      t1_s: np.ndarray | None = None) -> np.ndarray:
        a = np.asarray(a_xyz, float).reshape(-1, 3)
        b = np.asarray(b_xyz, float).reshape(-1, 3)
        self._segments += len(a)
        coords = np.stack([a[:, :2], b[:, :2]], axis=1)
        lines = shapely.linestrings(coords)
        zmin, zmax = np.minimum(a[:, 2], b[:, 2]), np.maximum(a[:, 2], b[:, 2])
        free = np.ones(len(a), bool)
        for zone, (lo, hi) in zip(self._zone, self._z, strict=True):
            in_z = (zmax >= lo) & (zmin <= hi)
            if in_z.any():
                free[in_z] &= ~shapely.intersects(zone, lines[in_z])
        return free

    def statistics(self) -> CheckerStatistics:
        return CheckerStatistics(self._points, self._segments)
