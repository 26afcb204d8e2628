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


class RasterChecker:
    """`CollisionChecker` for one altitude layer of a DEM, from the raster itself.

    `blocked` (ny, nx) marks the posts that are obstacles in the layer (terrain above its
    floor, nodata). The Euclidean distance transform gives, at every post, the distance to
    the nearest blocked post; a point is free when that distance at its nearest post, less
    half a pixel diagonal, is ≥ r, it lies inside the grid, and its altitude is inside
    [alt_lo_m, alt_hi_m]. Segments are sampled every half pixel and each sample must keep
    a further quarter pixel (half the sampling step) of margin.
    """

    def __init__(self, x0_m: float, y0_m: float, dx_m: float, dy_m: float,
                 blocked: np.ndarray, radius_m: float, alt_lo_m: float = -np.inf,
                 alt_hi_m: float = np.inf) -> None:
        from scipy.ndimage import distance_transform_edt

        self.radius_m = float(radius_m)
        self._x0, self._y0, self._dx, self._dy = x0_m, y0_m, dx_m, dy_m
        self.edt_m = distance_transform_edt(~blocked, sampling=(dy_m, dx_m))
        self._half_diag = 0.5 * float(np.hypot(dx_m, dy_m))
        self._step = 0.5 * min(dx_m, dy_m)
        self._alt = (alt_lo_m, alt_hi_m)
        self._points = 0
        self._segments = 0

    def _clearance(self, xy: np.ndarray) -> np.ndarray:
        ny, nx = self.edt_m.shape
        j = np.rint((xy[..., 0] - self._x0) / self._dx)
        i = np.rint((xy[..., 1] - self._y0) / self._dy)
        inside = (j >= 0) & (j <= nx - 1) & (i >= 0) & (i <= ny - 1)
        jj = np.clip(j, 0, nx - 1).astype(np.int64)
        ii = np.clip(i, 0, ny - 1).astype(np.int64)
        return np.where(inside, self.edt_m[ii, jj] - self._half_diag, -np.inf)

    def points_free(self, xyz: np.ndarray, t_s: np.ndarray | None = None) -> np.ndarray:
        p = np.asarray(xyz, float).reshape(-1, 3)
        self._points += len(p)
        in_layer = (p[:, 2] >= self._alt[0]) & (p[:, 2] <= self._alt[1])
        return in_layer & (self._clearance(p[:, :2]) >= self.radius_m)

    def segments_free(self, a_xyz: np.ndarray, b_xyz: np.ndarray,
                      t0_s: np.ndarray | None = None,
                      t1_s: np.ndarray | None = None) -> np.ndarray:
        a = np.asarray(a_xyz, float).reshape(-1, 3)
        b = np.asarray(b_xyz, float).reshape(-1, 3)
        self._segments += len(a)
        if len(a) == 0:
            return np.ones(0, bool)
        longest = float(np.max(np.hypot(*(b[:, :2] - a[:, :2]).T)))
        k = max(int(np.ceil(longest / self._step)), 1) + 1
        t = np.linspace(0.0, 1.0, k)
        pts = a[:, None, :2] + t[None, :, None] * (b[:, None, :2] - a[:, None, :2])
        margin = 0.5 * longest / (k - 1)
        ok = np.all(self._clearance(pts) - margin >= self.radius_m, axis=1)
        z_ok = ((np.minimum(a[:, 2], b[:, 2]) >= self._alt[0])
                & (np.maximum(a[:, 2], b[:, 2]) <= self._alt[1]))
        return ok & z_ok

    def statistics(self) -> CheckerStatistics:
        return CheckerStatistics(self._points, self._segments)
