"""Conservative polygon operations for the AMWG's steps A3 (simplification) and inflation.

Guarantees, and why they hold:

- `conservative_simplify(P, t)` ⊇ P. Douglas–Peucker with tolerance t keeps a subset of
  the vertices and replaces each removed run by a chord that every removed vertex is within
  t of; the run therefore lies in the chord's t-stadium (convex), and so does the region
  between run and chord. Hence P ⊆ DP(P) ⊕ t (Minkowski sum with a disc of radius t). We
  return DP(P) buffered by t with mitre joins (and square caps for collapsed parts), which
  contains the round buffer exactly — no arc approximation is involved. The property test
  suite checks containment on random worlds.
- `inflate(P, d)` ⊇ P ⊕ d. GEOS approximates round joins by chords *inside* the circle;
  mitre joins (limit 1.5: right angles stay square) and square caps contain the disc sweep
  exactly, and with the round style we enlarge the distance by 1/cos(π/4q) so the chords are
  tangent to or outside the true circle.
"""

from __future__ import annotations

import math
from enum import StrEnum

import shapely


class Join(StrEnum):
    """How an offset treats convex corners (both are conservative, see module docstring)."""

    MITRE = "mitre"
    ROUND = "round"


MITRE_LIMIT = 1.5
ROUND_QUAD_SEGS = 2


def inflate(geom: shapely.Geometry, dist_m: float, join: Join | str = Join.MITRE
            ) -> shapely.Geometry:
    """Outward offset of `geom` by at least `dist_m` everywhere (⊇ geom ⊕ disc(dist_m))."""
    if dist_m <= 0.0 or geom is None or shapely.is_empty(geom):
        return geom
    join = Join(join)
    if join is Join.MITRE:
        return shapely.buffer(geom, dist_m, join_style="mitre", mitre_limit=MITRE_LIMIT,
                              cap_style="square")
    d = dist_m / math.cos(math.pi / (4.0 * ROUND_QUAD_SEGS))
    return shapely.buffer(geom, d, quad_segs=ROUND_QUAD_SEGS)


def conservative_simplify(geom: shapely.Geometry, tolerance_m: float
                          ) -> shapely.Geometry:
    """Douglas–Peucker simplification that contains the original (see module docstring).

    Works element-wise on arrays of geometries as well as on one geometry.
    """
    if tolerance_m <= 0.0:
        return geom
    s = shapely.simplify(geom, tolerance_m, preserve_topology=True)
    s = shapely.make_valid(s)
    return shapely.buffer(s, tolerance_m, join_style="mitre", mitre_limit=MITRE_LIMIT,
                          cap_style="square")


def vertex_count(geom: shapely.Geometry) -> int:
    """Number of coordinates of a geometry (ring closures included)."""
    if geom is None:
        return 0
    return int(shapely.get_num_coordinates(geom))
