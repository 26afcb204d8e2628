"""What every planner run reports, and an independent flyability measure.

`PlannerRun` is the record the benchmark and the experiments aggregate: `samples` drawn,
`nodes` in the final tree(s), `checks` (validity queries through the shared collision world:
one state or one motion query counts one), wall time, the path and its length.

`flyable` measures the *returned geometry*, not what the planner claims: the discrete (Menger)
curvature of every three consecutive samples of the path, 4·area / (|ab|·|bc|·|ca|), must not
exceed 1/R (plus a tolerance). Arcs of radius ≥ R pass; a polyline corner sampled at any
spacing does not.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from planning.protocols import PlanStatus


@dataclass(frozen=True)
class PlannerRun:
    """One planning run of any planner on one case."""

    planner: str
    status: PlanStatus
    path_xy: np.ndarray | None  # (N, 2) samples every ≤ 5 m, or None
    length_m: float
    samples: int
    nodes: int
    checks: int
    forest_xy: np.ndarray  # (M, 2) tree nodes (for plots)
    forest_parent: np.ndarray  # (M,) parent index, −1 at roots
    wall_s: float = 0.0  # set by the runner (planning code reads no wall clock)
    collisions: int = 0  # extension attempts refused by the world
    forest_order: np.ndarray | None = None  # (M,) sample count when each node was added
    detail: str = ""
    path_alt_m: np.ndarray | None = None  # (N,) altitude of each path sample (layer changes)

    @property
    def success(self) -> bool:
        return self.status is PlanStatus.EXACT and self.path_xy is not None


def menger_curvature(xy: np.ndarray) -> np.ndarray:
    """(N − 2,) curvature 1/m of each three consecutive points (0 for collinear)."""
    p = np.asarray(xy, float)
    if p.shape[0] < 3:
        return np.zeros(0)
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab = np.linalg.norm(b - a, axis=1)
    bc = np.linalg.norm(c - b, axis=1)
    ca = np.linalg.norm(a - c, axis=1)
    cross = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                   - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    den = ab * bc * ca
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(den > 1e-12, 2.0 * cross / den, 0.0)
    # points repeated (zero-length steps) carry no curvature information
    return np.where((ab > 1e-6) & (bc > 1e-6), k, 0.0)


def flyable(xy: np.ndarray | None, turn_radius_m: float | None, rel_tol: float = 0.02) -> bool:
    """True if every discrete curvature of the sampled path is ≤ (1 + rel_tol)/R. Holonomic
    (R None or 0): every path is "flyable"."""
    if xy is None:
        return False
    if not turn_radius_m:
        return True
    k = menger_curvature(xy)
    return bool(k.size == 0 or k.max() <= (1.0 + rel_tol) / turn_radius_m)


def resample_polyline(xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """A polyline resampled every ≤ spacing_m along each segment (vertices kept)."""
    p = np.asarray(xy, float)
    out = [p[:1]]
    for a, b in itertools.pairwise(p):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing_m)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)
