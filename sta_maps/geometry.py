"""Conservative polygon operations for the AMWG's steps A3 (simplification) and inflation.

Guarantees, and why they hold:

- `conservative_simplify(P, t)` ⊇ P. Douglas–Peucker with tolerance t keeps a subset of
  the vertices and replaces each removed run by a chord that every removed vertex is within
  t of; the run therefore lies in the chord's t-stadium (convex), and so does the region
  between run and chord, hence P ⊆ DP(P) ⊕ t. GEOS's topology-preserving simplifier also
  drops ring *end points* in a second pass, which can put original points up to 2t from the
  result (found by the property tests), so the guarantee is made by construction instead of
  by the bound alone: the result is (DP(P) ⊕ t) ∪ P, with ⊕ t a mitre buffer (it contains
  the round buffer exactly, no arc approximation). Where the bound holds, P adds nothing to
  the union and no vertex; where it does not, the union keeps the few protruding bits.
- `inflate(P, d)` ⊇ P ⊕ d. GEOS approximates round joins by chords *inside* the circle;
  mitre joins (limit 1.5: right angles stay square) and square caps contain the disc sweep
  exactly. GEOS splits a round join of turn angle α into round(α / (π/2q)) chords, so one
  chord can span up to 1.5 quanta (3π/4q); with the round style we enlarge the distance by
  1/cos(3π/8q) so every chord lies on or outside the true circle. GEOS's offset curve can
  fail on edges of near-zero length (their direction is noise; found by the property
  tests), so vertices are first rounded to a `CLEAN_M` grid (each moves ≤ CLEAN_M/√2, so
  every edge is either zero or ≥ CLEAN_M long) and each polygon part is re-validated on its
  own when rounding made it invalid, with the "linework" method (even-odd faces, which away
  from the moved boundary match the original by winding numbers, plus every leftover edge as
  a line, so collapsed spikes stay; done per part because even-odd across touching parts
  cancels shared faces); every original point is then within 2·CLEAN_M of the result, and
  the offset distance is increased by 2·CLEAN_M.
"""

from __future__ import annotations

import math
from enum import StrEnum

import numpy as np
import shapely


class Join(StrEnum):
    """How an offset treats convex corners (both are conservative, see module docstring)."""

    MITRE = "mitre"
    ROUND = "round"


MITRE_LIMIT = 1.5
CLEAN_M = 1e-3
ROUND_QUAD_SEGS = 4


def inflate(geom: shapely.Geometry | np.ndarray, dist_m: float,
            join: Join | str = Join.MITRE) -> shapely.Geometry:
    """Outward offset of `geom` (a geometry, or an array of them taken together) by at least
    `dist_m` everywhere (⊇ geom ⊕ disc(dist_m)); one geometry comes back."""
    if isinstance(geom, np.ndarray):
        geom = shapely.geometrycollections(geom[~shapely.is_empty(geom)])
    if dist_m <= 0.0 or geom is None or shapely.is_empty(geom):
        return geom
    join = Join(join)
    parts = _rounded(geom)
    dist_m = dist_m + 2.0 * CLEAN_M
    dim = shapely.get_dimensions(parts)
    areas, lines = parts[dim == 2], parts[dim < 2]
    round_d = dist_m / math.cos(3.0 * math.pi / (8.0 * ROUND_QUAD_SEGS))
    # One buffer of the whole collection: GEOS unions the offset curves itself, which is
    # much cheaper than buffering every part and uniting the results.
    grown = []
    if areas.size:
        coll = shapely.geometrycollections(areas)
        if join is Join.MITRE:
            grown.append(shapely.buffer(coll, dist_m, join_style="mitre",
                                        mitre_limit=MITRE_LIMIT, cap_style="square"))
        else:
            grown.append(shapely.buffer(coll, round_d, quad_segs=ROUND_QUAD_SEGS))
    if lines.size:
        # Collapsed parts: dissolve back-and-forth runs first, and use round joins, which
        # (unlike a limited mitre) cover a full reversal.
        skel = shapely.union_all(lines)
        grown.append(shapely.buffer(skel, round_d, quad_segs=ROUND_QUAD_SEGS))
    return grown[0] if len(grown) == 1 else shapely.union_all(grown)


def _rounded(geom: shapely.Geometry) -> np.ndarray:
    """Parts of `geom` with vertices on the `CLEAN_M` grid, each valid (see docstring)."""
    parts = shapely.get_parts(geom)
    nested = shapely.get_num_geometries(parts) > 1
    while nested.any():
        parts = np.concatenate([parts[~nested], shapely.get_parts(parts[nested])])
        nested = shapely.get_num_geometries(parts) > 1
    parts = shapely.set_precision(parts, CLEAN_M, mode="pointwise")
    bad = ~shapely.is_valid(parts)
    if not bad.any():
        return parts
    # Linework repair of one part: faces by even-odd over the noded rounded rings (equal to
    # the original's inside/outside away from the moved boundary, by winding numbers) and
    # every other rounded edge kept as a line, so collapsed spikes stay.
    fixed = shapely.make_valid(parts[bad], method="linework")
    return np.concatenate([parts[~bad], fixed])


def conservative_simplify(geom: shapely.Geometry, tolerance_m: float
                          ) -> shapely.Geometry:
    """Douglas–Peucker simplification that contains the original (see module docstring).

    Works element-wise on arrays of geometries as well as on one geometry.
    """
    if tolerance_m <= 0.0:
        return geom
    with np.errstate(all="ignore"):  # GEOS raises FP flags on degenerate parts
        s = shapely.simplify(geom, tolerance_m, preserve_topology=True)
    s = shapely.make_valid(s)
    grown = shapely.buffer(s, tolerance_m, join_style="mitre", mitre_limit=MITRE_LIMIT,
                           cap_style="square")
    return shapely.union(grown, geom)


def vertex_count(geom: shapely.Geometry) -> int:
    """Number of coordinates of a geometry (ring closures included)."""
    if geom is None:
        return 0
    return int(shapely.get_num_coordinates(geom))
