"""Raster → obstacle footprints: the AMWG's step A (layer threshold, our A1) and step B's
contour extraction (our A2), source section IV-1 and Figure 18.

A1: for a layer [lo, hi], a post is an obstacle when its elevation is at or above
``lo − clearance`` or is nodata (NaN). By natural erosion the footprint at the floor contains
the footprint at every higher altitude of the layer, so it stands for the whole layer.

A2: `cv2.findContours` with ``RETR_CCOMP`` (two-level hierarchy: outer boundaries and their
holes; islands inside holes are again outer boundaries) traces the boundary *posts* of each
8-connected obstacle blob (pixel centres are the posts, `Terrain`'s grid convention). The
polygon through those posts contains every obstacle post of the blob (inside or on its
boundary); free posts inside a hole lie strictly inside the hole. One- and two-post blobs and
one-post-wide spikes give degenerate rings: they are kept as points / lines (``make_valid``
with the linework method), never dropped, so no obstacle post is lost.
"""

from __future__ import annotations

import numpy as np
import shapely

from sta_maps.terrain import Terrain


def obstacle_mask(terrain: Terrain, threshold_amsl_m: float) -> np.ndarray:
    """uint8 mask (rows south → north): 1 where the post is at/above the threshold or NaN."""
    z = terrain.elev_amsl_m
    with np.errstate(invalid="ignore"):
        m = ~(z < threshold_amsl_m)  # NaN compares False → obstacle
    return m.view(np.uint8) if m.dtype == np.bool_ else m.astype(np.uint8)


def mask_footprint(mask: np.ndarray, terrain: Terrain) -> np.ndarray:
    """Obstacle footprints of a mask as an array of valid shapely geometries (metres).

    Polygons (with holes) for regular blobs; points / lines / collections for degenerate
    ones. Their union contains every obstacle post.
    """
    import cv2

    contours, hierarchy = cv2.findContours(np.ascontiguousarray(mask, np.uint8),
                                           cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if len(contours) == 0:
        return np.empty(0, dtype=object)
    hier = hierarchy[0]
    parent = hier[:, 3]
    sizes = np.fromiter((c.shape[0] for c in contours), np.int64, len(contours))
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(float)
    xy = np.column_stack([terrain.x0_m + pts[:, 0] * terrain.dx_m,
                          terrain.y0_m + pts[:, 1] * terrain.dy_m])
    ring_of = np.repeat(np.arange(len(contours)), sizes)
    outer = parent < 0
    # Holes with < 3 posts cannot be rings; dropping a hole only enlarges its obstacle.
    usable = np.where(outer, True, sizes >= 3)
    # Ring membership → polygon index: an outer contour is its own polygon, a hole joins its
    # parent's polygon.
    poly_of_ring = np.where(outer, np.arange(len(contours)), parent)
    out: list[np.ndarray] = []
    big_outer = outer & (sizes >= 3)
    keep_ring = usable & big_outer[poly_of_ring]
    if keep_ring.any():
        sel = keep_ring[ring_of]
        r_ids = np.flatnonzero(keep_ring)
        # Ring ids renumbered 0..n-1 in order; shapely closes each ring itself.
        new_id = np.full(len(contours), -1, np.int64)
        new_id[r_ids] = np.arange(r_ids.size)
        rings = shapely.linearrings(xy[sel], indices=new_id[ring_of[sel]])
        ring_poly = poly_of_ring[r_ids]
        ring_is_outer = outer[r_ids]
        # Shell first, then holes, per polygon.
        o = np.lexsort((~ring_is_outer, ring_poly))
        _, poly_idx = np.unique(ring_poly[o], return_inverse=True)
        polys = shapely.polygons(rings[o], indices=poly_idx)
        bad = ~shapely.is_valid(polys)
        if bad.any():
            polys[bad] = shapely.make_valid(polys[bad], method="linework")
        out.append(polys)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    one = np.flatnonzero(outer & (sizes == 1))
    if one.size:
        out.append(shapely.points(xy[starts[one]]))
    two = np.flatnonzero(outer & (sizes == 2))
    if two.size:
        seg = np.stack([xy[starts[two]], xy[starts[two] + 1]], axis=1)
        out.append(shapely.linestrings(seg))
    return np.concatenate(out) if out else np.empty(0, dtype=object)
