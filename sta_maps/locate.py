"""Point location in a layer's trapezoidal cells (the STA map's "which cell am I in" query,
source section IV-1: the decomposition exists to make point location fast in flight).

Index: per layer, the distinct cell abscissae split the plane into slabs; each slab lists
the cells spanning it sorted bottom to top (cells are disjoint, so this order holds at every
x in the slab). A batch of queries is answered with one `searchsorted` for the slabs and a
vectorised binary search over the cells' bottom edges inside each query's slab, followed by
a test against the found cell's top edge: O(log n) per point, no Python loop per point.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


def _side_y(gc: np.ndarray, x: np.ndarray, left: int, right: int) -> np.ndarray:
    """Height at `x` of the edge from column `left` (at xl) to `right` (at xr), exact at the
    ends (so a point on a corner compares equal to it)."""
    xl, xr = gc[:, 0], gc[:, 1]
    y = gc[:, left] + (gc[:, right] - gc[:, left]) * (x - xl) / (xr - xl)
    return np.where(x == xr, gc[:, right], np.where(x == xl, gc[:, left], y))


def _lerp(xl: float, xr: float, yl: float, yr: float, x: float) -> float:
    if x == xr:
        return yr
    if x == xl:
        return yl
    return yl + (yr - yl) * (x - xl) / (xr - xl)


@dataclass(frozen=True)
class _LayerIndex:
    xs: np.ndarray          # (S+1,) slab boundaries
    slab_ptr: np.ndarray    # (S+1,) CSR offsets into `cells`
    cells: np.ndarray       # global cell indices, per slab bottom → top
    max_per_slab: int
    lists: dict[str, list] = field(default_factory=dict, compare=False, repr=False)

    def as_lists(self) -> tuple[list[float], list[int], list[int]]:
        """The index as Python lists (fast scalar access for `locate_point`)."""
        if not self.lists:
            self.lists["xs"] = self.xs.tolist()
            self.lists["ptr"] = self.slab_ptr.tolist()
            self.lists["cells"] = self.cells.tolist()
        return self.lists["xs"], self.lists["ptr"], self.lists["cells"]


@dataclass(frozen=True)
class CellLocator:
    """Slab index over every layer of a map; `locate` answers batches of points."""

    geom: np.ndarray
    layers: tuple[_LayerIndex, ...]

    @classmethod
    def build(cls, geom: np.ndarray, layer_cell_start: np.ndarray) -> CellLocator:
        idx = []
        for k in range(len(layer_cell_start) - 1):
            lo, hi = int(layer_cell_start[k]), int(layer_cell_start[k + 1])
            g = geom[lo:hi]
            if g.shape[0] == 0:
                idx.append(_LayerIndex(np.zeros(1), np.zeros(1, np.int64),
                                       np.zeros(0, np.int64), 0))
                continue
            xs = np.unique(np.concatenate([g[:, 0], g[:, 1]]))
            s0 = np.searchsorted(xs, g[:, 0])
            s1 = np.searchsorted(xs, g[:, 1])
            cnt = s1 - s0
            cell = np.repeat(np.arange(g.shape[0]), cnt)
            first = np.repeat(np.cumsum(cnt) - cnt, cnt)
            slab = s0[cell] + (np.arange(int(cnt.sum())) - first)
            xm = 0.5 * (xs[slab] + xs[slab + 1])
            gc = g[cell]
            yb = gc[:, 2] + (gc[:, 4] - gc[:, 2]) * (xm - gc[:, 0]) / (gc[:, 1] - gc[:, 0])
            order = np.lexsort((yb, slab))
            per = np.bincount(slab, minlength=xs.size - 1)
            ptr = np.concatenate([[0], np.cumsum(per)]).astype(np.int64)
            idx.append(_LayerIndex(xs, ptr, (cell[order] + lo).astype(np.int64),
                                   int(per.max()) if per.size else 0))
        return cls(np.asarray(geom, float), tuple(idx))

    @cached_property
    def _geom_rows(self) -> list[tuple[float, ...]]:
        return [tuple(r) for r in self.geom.tolist()]

    def locate_point(self, x_m: float, y_m: float, layer: int) -> int:
        """`locate` for one point without numpy overhead (a few µs): global cell or -1."""
        if not 0 <= layer < len(self.layers):
            raise ValueError(f"layer {layer} does not exist (map has {len(self.layers)})")
        xs, ptr, cells = self.layers[layer].as_lists()
        if not cells or math.isnan(y_m) or math.isnan(x_m):
            return -1
        s = len(xs) - 2 if x_m == xs[-1] else bisect_right(xs, x_m) - 1
        if s < 0 or s >= len(xs) - 1:
            return -1
        c = self._search_point(ptr, cells, s, x_m, y_m)
        if c < 0 and s > 0 and x_m == xs[s]:
            c = self._search_point(ptr, cells, s - 1, x_m, y_m)
        return c

    def _search_point(self, ptr: list[int], cells: list[int], s: int, x_m: float,
                      y_m: float) -> int:
        g = self._geom_rows
        tol = 1e-9 * (1.0 + abs(y_m))
        first, lo, hi = ptr[s], ptr[s], ptr[s + 1]
        while lo < hi:
            mid = (lo + hi) // 2
            xl, xr, ybl, _, ybr, _ = g[cells[mid]]
            if _lerp(xl, xr, ybl, ybr, x_m) <= y_m + tol:
                lo = mid + 1
            else:
                hi = mid
        if lo - 1 < first:
            return -1
        c = cells[lo - 1]
        xl, xr, _, ytl, _, ytr = g[c]
        return c if y_m <= _lerp(xl, xr, ytl, ytr, x_m) + tol else -1

    def _search(self, li: _LayerIndex, s: np.ndarray, xq: np.ndarray, yq: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised search of slab `s[i]` for point i: (found (n,) bool, cell (n,))."""
        lo = li.slab_ptr[s].copy()
        hi = li.slab_ptr[s + 1].copy()
        g = self.geom
        tol = 1e-9 * (1.0 + np.abs(yq))
        # Binary search: last cell in the slab whose bottom edge at xq is ≤ yq.
        while True:
            act = lo < hi
            if not act.any():
                break
            mid = (lo + hi) // 2
            gc = g[li.cells[np.minimum(mid, li.cells.size - 1)]]
            below = act & (_side_y(gc, xq, 2, 4) <= yq + tol)
            lo = np.where(below, mid + 1, lo)
            hi = np.where(act & ~below, mid, hi)
        cand = lo - 1
        ok = cand >= li.slab_ptr[s]
        c = li.cells[np.where(ok, cand, 0)]
        ok &= yq <= _side_y(g[c], xq, 3, 5) + tol
        return ok, c

    def locate(self, xy: np.ndarray, layer: int) -> np.ndarray:
        """Global index of the cell of `layer` containing each point of `xy` (N, 2), or -1.

        Points on a shared side belong to one of the cells sharing it; boundaries count as
        inside (closed cells).
        """
        pts = np.asarray(xy, dtype=float)
        if pts.ndim == 1:
            pts = pts.reshape(1, 2)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"xy must have shape (N, 2), got {pts.shape}")
        if not 0 <= layer < len(self.layers):
            raise ValueError(f"layer {layer} does not exist (map has {len(self.layers)})")
        li = self.layers[layer]
        n = pts.shape[0]
        out = np.full(n, -1, np.int64)
        if li.cells.size == 0 or n == 0:
            return out
        x, y = pts[:, 0], pts[:, 1]
        xs = li.xs
        s = np.searchsorted(xs, x, side="right") - 1
        s = np.where(x == xs[-1], xs.size - 2, s)  # the last boundary belongs to the last slab
        inside = (s >= 0) & (s < xs.size - 1) & np.isfinite(y)
        q = np.flatnonzero(inside)
        s = s[q]
        xq, yq = x[q], y[q]
        ok, c = self._search(li, s, xq, yq)
        out[q[ok]] = c[ok]
        # A point on a slab boundary may lie on the right side of a cell of the slab before
        # (closed cells): look there too when the slab it fell into has no cell for it.
        again = np.flatnonzero(~ok & (s > 0) & (xq == xs[s]))
        if again.size:
            ok2, c2 = self._search(li, s[again] - 1, xq[again], yq[again])
            out[q[again[ok2]]] = c2[ok2]
        return out

