"""Dubins paths: shortest curvature-bounded planar paths between two poses (source IV-2-2).

Implements the Dubins curves of the dissertation's section IV-2 (Figure 26, eqs. 4.2.1–4.2.4,
Table 2) for a fixed-wing aircraft flying level at constant airspeed and bank, so that its
turn radius R is constant (eq. 3.2.4, see `planning.trajectory.turn_radius_m`):

- equal radii, all six words (LSL, RSR, LSR, RSL, RLR, LRL): a closed form in normalised
  coordinates (Shkel & Lumelsky; the same formulas as OMPL's `DubinsStateSpace`), both as a
  scalar pure-Python query (`shortest`, `path_for_word`) and vectorised over numpy arrays
  (`shortest_batch`, `all_words_batch`);
- unequal radii CSC (Table 2: r1 on the start circle, r2 on the goal circle; words LSL, RSR,
  LSR, RSL): tangent lines between two circles of different radii (`shortest_unequal`,
  `csc_unequal`). The derivation is in `csc_unequal`'s docstring and docs/trajectories.md.

Conventions: poses are ``(x_m, y_m, psi_rad)`` in the local east-north-up frame, with the
heading ``psi = atan2(dy, dx)`` (mathematical convention: 0 = east, +π/2 = north,
counter-clockwise positive). A left turn (L) is counter-clockwise (ψ increases), a right turn
(R) clockwise. Compass course (0 = north, clockwise) is ``π/2 − ψ`` and is used only at the
MAVLink edge (`compass_course_rad` / `heading_from_compass_rad` convert).

A `DubinsPath` is a tuple of primitives (`Arc`, `Line`) that can be sampled at any spacing.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

TWO_PI = 2.0 * math.pi
# Angles within _SNAP rad of a full turn count as no turn, and poses closer than _EPS (in
# radii and radians) as identical. OMPL uses 5e-7 and 1e-6, which leaves end-pose errors of
# ~5e-7 × the straight length; these keep them at rounding level.
_EPS = 1e-10
_SNAP = 1e-10
_ZERO = -1e-10
_COINCIDENT = 1e-12  # start and goal circles of LSL/RSR are one circle below this (× (1+d))
_BATCH_CHUNK = 32768  # pose pairs per vectorised chunk: keeps the temporaries in cache


class Word(enum.IntEnum):
    """The six Dubins words; the integer values are what `shortest_batch` returns."""

    LSL = 0
    RSR = 1
    LSR = 2
    RSL = 3
    RLR = 4
    LRL = 5

    @property
    def turns(self) -> tuple[int, int, int]:
        """Signed curvature direction of the three segments: +1 left, −1 right, 0 straight."""
        return _WORD_TURNS[self]

    @property
    def is_csc(self) -> bool:
        return self.turns[1] == 0


_WORD_TURNS: dict[Word, tuple[int, int, int]] = {
    Word.LSL: (1, 0, 1),
    Word.RSR: (-1, 0, -1),
    Word.LSR: (1, 0, -1),
    Word.RSL: (-1, 0, 1),
    Word.RLR: (-1, 1, -1),
    Word.LRL: (1, -1, 1),
}
CSC_WORDS: tuple[Word, ...] = (Word.LSL, Word.RSR, Word.LSR, Word.RSL)


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def compass_course_rad(psi_rad: float) -> float:
    """Compass course (0 = north, clockwise, [0, 2π)) of an ENU heading ψ = atan2(dy, dx)."""
    return (math.pi / 2.0 - psi_rad) % TWO_PI


def heading_from_compass_rad(course_rad: float) -> float:
    """ENU heading ψ (atan2 convention, [−π, π)) of a compass course."""
    return (math.pi / 2.0 - course_rad + math.pi) % TWO_PI - math.pi


# --------------------------------------------------------------------------- primitives


@dataclass(frozen=True)
class Line:
    """A straight segment from `start_xy` along heading `heading_rad` for `length_m`."""

    start_x_m: float
    start_y_m: float
    heading_rad: float
    length_m: float

    curvature_per_m: float = 0.0

    def poses_at(self, s_m: np.ndarray) -> np.ndarray:
        """(N, 3) poses x, y, ψ at arc lengths `s_m` (0 … length_m) along the line."""
        s = np.asarray(s_m, float)
        c, sn = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return np.column_stack([self.start_x_m + c * s, self.start_y_m + sn * s,
                                np.full(s.shape, self.heading_rad)])

    @property
    def end_pose(self) -> tuple[float, float, float]:
        return (self.start_x_m + math.cos(self.heading_rad) * self.length_m,
                self.start_y_m + math.sin(self.heading_rad) * self.length_m, self.heading_rad)


@dataclass(frozen=True)
class Arc:
    """A circular arc of radius `radius_m` about (`center_x_m`, `center_y_m`).

    `direction` is +1 for a left (counter-clockwise) turn, −1 for a right (clockwise) turn.
    `start_angle_rad` is the polar angle of the start point seen from the centre and
    `sweep_rad` ≥ 0 the angle turned; the end polar angle is
    ``start_angle_rad + direction · sweep_rad``. The heading on the arc is the polar angle
    + direction · π/2.
    """

    center_x_m: float
    center_y_m: float
    radius_m: float
    direction: int
    start_angle_rad: float
    sweep_rad: float

    @property
    def end_angle_rad(self) -> float:
        return self.start_angle_rad + self.direction * self.sweep_rad

    @property
    def length_m(self) -> float:
        return self.radius_m * self.sweep_rad

    @property
    def curvature_per_m(self) -> float:
        return 1.0 / self.radius_m

    def poses_at(self, s_m: np.ndarray) -> np.ndarray:
        """(N, 3) poses x, y, ψ at arc lengths `s_m` (0 … length_m) along the arc."""
        s = np.asarray(s_m, float)
        ang = self.start_angle_rad + self.direction * s / self.radius_m
        return np.column_stack([self.center_x_m + self.radius_m * np.cos(ang),
                                self.center_y_m + self.radius_m * np.sin(ang),
                                ang + self.direction * (math.pi / 2.0)])

    @property
    def end_pose(self) -> tuple[float, float, float]:
        a = self.end_angle_rad
        return (self.center_x_m + self.radius_m * math.cos(a),
                self.center_y_m + self.radius_m * math.sin(a),
                a + self.direction * math.pi / 2.0)


Primitive = Line | Arc


def _chain(start: tuple[float, float, float], turns: Sequence[int],
           lengths_m: Sequence[float], radii_m: Sequence[float]) -> tuple[Primitive, ...]:
    # Inlined geometry (this is most of a scalar query's cost): an arc's centre is one radius
    # to the turn's side of the heading, and its end lies at polar angle ψ_end − turn·π/2.
    x, y, psi = start
    prims: list[Primitive] = []
    for turn, length, radius in zip(turns, lengths_m, radii_m, strict=True):
        length = float(length)
        if turn == 0:
            prims.append(Line(x, y, psi, length))
            x += math.cos(psi) * length
            y += math.sin(psi) * length
        else:
            r = float(radius)
            sweep = length / r
            cx = x - turn * r * math.sin(psi)
            cy = y + turn * r * math.cos(psi)
            prims.append(Arc(cx, cy, r, turn, psi - turn * (math.pi / 2.0), sweep))
            psi += turn * sweep
            x = cx + turn * r * math.sin(psi)
            y = cy - turn * r * math.cos(psi)
    return tuple(prims)


def sample_primitives(primitives: Sequence[Primitive], spacing_m: float) -> np.ndarray:
    """(N, 3) poses x, y, ψ every ≤ `spacing_m` along a chain, both ends included.

    The spacing is uniform in arc length over the whole chain (N = ⌈L/spacing⌉ + 1), so
    the joints between primitives need not fall on samples. ψ is continuous (not wrapped).
    """
    if not spacing_m > 0.0 or not math.isfinite(spacing_m):
        raise ValueError(f"spacing_m must be a positive finite number, got {spacing_m}")
    lengths = np.array([p.length_m for p in primitives], float)
    total = float(lengths.sum())
    n = max(math.ceil(total / spacing_m - 1e-9), 1) + 1
    s = np.linspace(0.0, total, n)
    return poses_along(primitives, s)


def poses_along(primitives: Sequence[Primitive], s_m: np.ndarray) -> np.ndarray:
    """(N, 3) poses x, y, ψ at arc lengths `s_m` along a chain of primitives (clipped)."""
    lengths = np.array([p.length_m for p in primitives], float)
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.clip(np.asarray(s_m, float), 0.0, bounds[-1])
    idx = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, len(primitives) - 1)
    out = np.empty((s.size, 3))
    psi_offset = 0.0
    for k, prim in enumerate(primitives):
        mask = idx == k
        # Headings are unwrapped along the chain so finite differences on ψ are meaningful.
        start_psi = prim.poses_at(np.zeros(1))[0, 2]
        if k == 0:
            psi_offset = 0.0
        else:
            prev_end = primitives[k - 1].end_pose[2] + psi_offset
            psi_offset = prev_end - start_psi
        if np.any(mask):
            poses = prim.poses_at(s[mask] - bounds[k])
            poses[:, 2] += psi_offset
            out[mask] = poses
    return out


# --------------------------------------------------------------------------- paths


@dataclass(frozen=True)
class DubinsPath:
    """A Dubins path: three primitives (an arc, a line or arc, an arc) joining two poses.

    `segment_lengths_m` are the lengths of the three segments (a zero-length segment is
    kept, so the word stays readable); `radii_m` the radius of each segment (the line's is
    inf). The curvature is bounded by `max_curvature_per_m` = 1 / min radius. The
    `primitives` are built on first use (most scalar queries only need the length).
    """

    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    word: Word
    segment_lengths_m: tuple[float, float, float]
    radii_m: tuple[float, float, float]

    @cached_property
    def primitives(self) -> tuple[Primitive, ...]:
        """Arc / line / arc chained from `start` (an immutable tuple, computed once)."""
        return _chain(self.start, self.word.turns, self.segment_lengths_m, self.radii_m)

    @property
    def length_m(self) -> float:
        return float(sum(self.segment_lengths_m))

    @property
    def max_curvature_per_m(self) -> float:
        return 1.0 / min(self.radii_m)

    @property
    def end_pose(self) -> tuple[float, float, float]:
        """The pose reached by flying the primitives (equals `goal` up to rounding)."""
        return self.primitives[-1].end_pose

    def sample(self, spacing_m: float) -> np.ndarray:
        """(N, 3) poses x_m, y_m, ψ_rad every ≤ `spacing_m`, start and goal included."""
        return sample_primitives(self.primitives, spacing_m)

    def poses_at(self, s_m: np.ndarray) -> np.ndarray:
        """(N, 3) poses at arc lengths `s_m` from the start."""
        return poses_along(self.primitives, s_m)


def _mod2pi(x: float) -> float:
    if _ZERO < x < 0.0:
        return 0.0
    xm = x - TWO_PI * math.floor(x / TWO_PI)
    return 0.0 if TWO_PI - xm < _SNAP else xm


def _normalise(start: Sequence[float], goal: Sequence[float],
               radius_m: float) -> tuple[float, float, float]:
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = math.hypot(dx, dy) / radius_m
    th = math.atan2(dy, dx) if d > 0.0 else 0.0
    return d, _mod2pi(start[2] - th), _mod2pi(goal[2] - th)


def _words_normalised(d: float, alpha: float,
                      beta: float) -> list[tuple[Word, float, float, float]]:
    """(word, t, p, q) of every word that exists, in units of the radius."""
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    cab = ca * cb + sa * sb
    out: list[tuple[Word, float, float, float]] = []
    if d < _EPS and abs(alpha - beta) < _EPS:
        return [(Word.LSL, 0.0, d, 0.0)]
    tmp = 2.0 + d * d - 2.0 * (cab - d * (sa - sb))
    tiny = _COINCIDENT * (1.0 + d)
    if tmp >= _ZERO:
        if math.hypot(cb - ca, d + sa - sb) < tiny:  # one circle: the line has no direction
            out.append((Word.LSL, _mod2pi(beta - alpha), 0.0, 0.0))
        else:
            th = math.atan2(cb - ca, d + sa - sb)
            out.append((Word.LSL, _mod2pi(th - alpha), math.hypot(cb - ca, d + sa - sb),
                        _mod2pi(beta - th)))
    tmp = 2.0 + d * d - 2.0 * (cab - d * (sb - sa))
    if tmp >= _ZERO:
        if math.hypot(ca - cb, d - sa + sb) < tiny:
            out.append((Word.RSR, _mod2pi(alpha - beta), 0.0, 0.0))
        else:
            th = math.atan2(ca - cb, d - sa + sb)
            out.append((Word.RSR, _mod2pi(alpha - th), math.hypot(ca - cb, d - sa + sb),
                        _mod2pi(th - beta)))
    tmp = -2.0 + d * d + 2.0 * (cab + d * (sa + sb))
    if tmp >= _ZERO:
        p = math.sqrt(max(tmp, 0.0))
        th = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out.append((Word.LSR, _mod2pi(th - alpha), p, _mod2pi(th - _mod2pi(beta))))
    tmp = d * d - 2.0 + 2.0 * (cab - d * (sa + sb))
    if tmp >= _ZERO:
        p = math.sqrt(max(tmp, 0.0))
        th = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out.append((Word.RSL, _mod2pi(alpha - th), p, _mod2pi(beta - th)))
    tmp = 0.125 * (6.0 - d * d + 2.0 * (cab + d * (sa - sb)))
    if abs(tmp) < 1.0:
        p = TWO_PI - math.acos(tmp)
        th = math.atan2(ca - cb, d - sa + sb)
        t = _mod2pi(alpha - th + 0.5 * p)
        out.append((Word.RLR, t, p, _mod2pi(alpha - beta - t + p)))
    tmp = 0.125 * (6.0 - d * d + 2.0 * (cab - d * (sa - sb)))
    if abs(tmp) < 1.0:
        p = TWO_PI - math.acos(tmp)
        th = math.atan2(ca - cb, d + sa - sb)
        t = _mod2pi(-alpha - th + 0.5 * p)
        out.append((Word.LRL, t, p, _mod2pi(_mod2pi(beta) - alpha - t + p)))
    return out


def _check_radius(radius_m: float, name: str = "radius_m") -> float:
    r = float(radius_m)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"{name} must be a positive finite number of metres, got {radius_m}")
    return r


def _check_pose(pose: Sequence[float], name: str) -> tuple[float, float, float]:
    if len(pose) != 3:
        raise ValueError(f"{name} must be (x_m, y_m, psi_rad), got {pose!r}")
    x, y, psi = (float(v) for v in pose)
    if not all(math.isfinite(v) for v in (x, y, psi)):
        raise ValueError(f"{name} must be finite, got {pose!r}")
    return x, y, psi


def _build(start: tuple[float, float, float], goal: tuple[float, float, float], word: Word,
           lengths_m: tuple[float, float, float], radii_m: tuple[float, float, float]
           ) -> DubinsPath:
    return DubinsPath(start, goal, word, lengths_m, radii_m)


def all_paths(start: Sequence[float], goal: Sequence[float],
              radius_m: float) -> dict[Word, DubinsPath]:
    """Every existing equal-radius Dubins path between two poses, keyed by word."""
    r = _check_radius(radius_m)
    s, g = _check_pose(start, "start"), _check_pose(goal, "goal")
    radii = {True: (r, math.inf, r), False: (r, r, r)}
    paths: dict[Word, DubinsPath] = {}
    for word, t, p, q in _words_normalised(*_normalise(s, g, r)):
        paths[word] = _build(s, g, word, (t * r, p * r, q * r), radii[word.is_csc])
    return paths


def path_for_word(start: Sequence[float], goal: Sequence[float], radius_m: float,
                  word: Word) -> DubinsPath | None:
    """The equal-radius Dubins path of one word, or None where that word does not exist."""
    return all_paths(start, goal, radius_m).get(Word(word))


def shortest(start: Sequence[float], goal: Sequence[float], radius_m: float) -> DubinsPath:
    """The shortest equal-radius Dubins path from `start` to `goal` (poses x_m, y_m, ψ_rad).

    Scalar query in pure Python (no numpy on the hot path): a few microseconds.
    """
    r = _check_radius(radius_m)
    s, g = _check_pose(start, "start"), _check_pose(goal, "goal")
    best = min(_words_normalised(*_normalise(s, g, r)), key=lambda w: w[1] + w[2] + w[3])
    word, t, p, q = best
    radii = (r, math.inf, r) if word.is_csc else (r, r, r)
    return _build(s, g, word, (t * r, p * r, q * r), radii)


def shortest_length_m(start: Sequence[float], goal: Sequence[float], radius_m: float) -> float:
    """Length (m) of the shortest equal-radius Dubins path, without building the path.

    The metric a planner needs (what OMPL's `DubinsStateSpace.distance` returns).
    """
    r = _check_radius(radius_m)
    s, g = _check_pose(start, "start"), _check_pose(goal, "goal")
    words = _words_normalised(*_normalise(s, g, r))
    return r * min(t + p + q for _, t, p, q in words)


# --------------------------------------------------------------------------- batched


def _mod2pi_np(x: np.ndarray) -> np.ndarray:
    xm = x - TWO_PI * np.floor(x * (1.0 / TWO_PI))
    # One test covers tiny negatives (xm just below 2π) and rounding up to 2π itself.
    return np.where(TWO_PI - xm < _SNAP, 0.0, xm)


def _all_words_chunk(start: np.ndarray, goal: np.ndarray, inv_r: float) -> np.ndarray:
    """Normalised (t, p, q) of the six words for one chunk: (6, 3, n); missing words inf.

    Mask-free: every word is evaluated on the whole chunk (invalid square roots and arc
    cosines are clamped, then the word's lengths replaced by inf), which is faster in numpy
    than gathering the valid subset.
    """
    dx = goal[:, 0] - start[:, 0]
    dy = goal[:, 1] - start[:, 1]
    # sqrt of squares, not np.hypot: hypot's overflow care costs ~50 ns per element here.
    d = np.sqrt(dx * dx + dy * dy) * inv_r
    th0 = np.arctan2(dy, dx)
    alpha = _mod2pi_np(start[:, 2] - th0)
    beta = _mod2pi_np(goal[:, 2] - th0)
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    cab = ca * cb + sa * sb
    d2 = d * d
    n = d.size
    tpq = np.empty((6, 3, n))
    smsb = sa - sb
    cbmca = cb - ca
    tiny = _COINCIDENT * (1.0 + d)
    # LSL and LRL share the angle θ of (cb − ca, d + sa − sb); RSR and RLR of (ca − cb, …).
    # LSL/RSR always exist; p is the norm of the same vector (the centres' distance / R).
    # On one circle (norm ≈ 0) the atan2 of two rounding residues is meaningless: one arc.
    cb2 = cbmca * cbmca
    p_l = np.sqrt(cb2 + (d + smsb) ** 2)
    th_l = np.arctan2(cbmca, d + smsb)
    one = p_l < tiny
    tpq[0, 0] = np.where(one, _mod2pi_np(beta - alpha), _mod2pi_np(th_l - alpha))
    tpq[0, 1] = np.where(one, 0.0, p_l)
    tpq[0, 2] = np.where(one, 0.0, _mod2pi_np(beta - th_l))
    p_r = np.sqrt(cb2 + (d - smsb) ** 2)
    th_r = np.arctan2(-cbmca, d - smsb)
    one = p_r < tiny
    tpq[1, 0] = np.where(one, _mod2pi_np(alpha - beta), _mod2pi_np(alpha - th_r))
    tpq[1, 1] = np.where(one, 0.0, p_r)
    tpq[1, 2] = np.where(one, 0.0, _mod2pi_np(th_r - beta))
    spsb = sa + sb
    capcb = ca + cb
    tmp = -2.0 + d2 + 2.0 * (cab + d * spsb)
    p = np.sqrt(np.maximum(tmp, 0.0))
    th = np.arctan2(-capcb, d + spsb) - np.arctan2(-2.0, p)
    bad = tmp < _ZERO
    tpq[2, 0] = np.where(bad, np.inf, _mod2pi_np(th - alpha))
    tpq[2, 1] = p
    tpq[2, 2] = _mod2pi_np(th - beta)
    tmp = d2 - 2.0 + 2.0 * (cab - d * spsb)
    p = np.sqrt(np.maximum(tmp, 0.0))
    th = np.arctan2(capcb, d - spsb) - np.arctan2(2.0, p)
    bad = tmp < _ZERO
    tpq[3, 0] = np.where(bad, np.inf, _mod2pi_np(alpha - th))
    tpq[3, 1] = p
    tpq[3, 2] = _mod2pi_np(beta - th)
    base = 6.0 - d2 + 2.0 * cab
    tmp = 0.125 * (base + 2.0 * d * smsb)
    p = TWO_PI - np.arccos(np.clip(tmp, -1.0, 1.0))
    t = _mod2pi_np(alpha - th_r + 0.5 * p)
    tpq[4, 0] = np.where(np.abs(tmp) < 1.0, t, np.inf)
    tpq[4, 1] = p
    tpq[4, 2] = _mod2pi_np(alpha - beta - t + p)
    tmp = 0.125 * (base - 2.0 * d * smsb)
    p = TWO_PI - np.arccos(np.clip(tmp, -1.0, 1.0))
    t = _mod2pi_np(th_l - alpha + 0.5 * p)
    tpq[5, 0] = np.where(np.abs(tmp) < 1.0, t, np.inf)
    tpq[5, 1] = p
    tpq[5, 2] = _mod2pi_np(beta - alpha - t + p)
    same = (d < _EPS) & (np.abs(alpha - beta) < _EPS)
    if np.any(same):
        tpq[:, :, same] = np.inf
        tpq[0, :, same] = 0.0
    return tpq


def _as_poses(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a, float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array of x_m, y_m, psi_rad, got shape "
                         f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def all_words_batch(start: np.ndarray, goal: np.ndarray,
                    radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Every word for N pose pairs: lengths (N, 6) metres (inf where a word does not exist)
    and segment lengths (N, 6, 3) metres, columns in `Word` order."""
    r = _check_radius(radius_m)
    s, g = _as_poses(start, "start"), _as_poses(goal, "goal")
    if s.shape != g.shape:
        raise ValueError(f"start {s.shape} and goal {g.shape} must have the same shape")
    n = s.shape[0]
    lengths = np.empty((n, 6))
    params = np.empty((n, 6, 3))
    for lo in range(0, n, _BATCH_CHUNK):
        hi = min(lo + _BATCH_CHUNK, n)
        tpq = _all_words_chunk(s[lo:hi], g[lo:hi], 1.0 / r)
        params[lo:hi] = np.transpose(tpq, (2, 0, 1)) * r
        lengths[lo:hi] = tpq.sum(axis=1).T * r
    return lengths, params


def shortest_batch(start: np.ndarray, goal: np.ndarray,
                   radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shortest equal-radius Dubins paths for N pose pairs, vectorised.

    `start`, `goal`: (N, 3) arrays of x_m, y_m, psi_rad. Returns ``lengths_m`` (N,),
    ``words`` (N,) int8 (`Word` values) and ``params_m`` (N, 3), the lengths in metres of
    the three segments (first turn, middle, last turn). `path_from_params` rebuilds a
    `DubinsPath` from one row.
    """
    r = _check_radius(radius_m)
    s, g = _as_poses(start, "start"), _as_poses(goal, "goal")
    if s.shape != g.shape:
        raise ValueError(f"start {s.shape} and goal {g.shape} must have the same shape")
    n = s.shape[0]
    lengths = np.empty(n)
    words = np.empty(n, np.int8)
    params = np.empty((n, 3))
    for lo in range(0, n, _BATCH_CHUNK):
        hi = min(lo + _BATCH_CHUNK, n)
        tpq = _all_words_chunk(s[lo:hi], g[lo:hi], 1.0 / r)
        tot = tpq[:, 0] + tpq[:, 1] + tpq[:, 2]  # (6, n); inf where a word does not exist
        # Running minimum over the six rows: faster than argmin along the short axis, and
        # ties keep the first word as argmin would.
        best = np.zeros(hi - lo, np.int8)
        cur = tot[0].copy()
        for k in range(1, 6):
            better = tot[k] < cur
            np.copyto(cur, tot[k], where=better)
            best[better] = k
        cols = np.arange(hi - lo)
        lengths[lo:hi] = cur * r
        words[lo:hi] = best
        params[lo:hi] = tpq[best, :, cols] * r
    return lengths, words, params


def path_from_params(start: Sequence[float], word: int, params_m: Sequence[float],
                     radius_m: float) -> DubinsPath:
    """Rebuild the `DubinsPath` of one row of `shortest_batch` (the goal is the end pose)."""
    r = _check_radius(radius_m)
    s = _check_pose(start, "start")
    w = Word(int(word))
    lengths = (float(params_m[0]), float(params_m[1]), float(params_m[2]))
    radii = (r, math.inf, r) if w.is_csc else (r, r, r)
    end = _chain(s, w.turns, lengths, radii)[-1].end_pose
    return DubinsPath(s, end, w, lengths, radii)


# --------------------------------------------------------------------------- unequal radii


def turn_center(pose: Sequence[float], radius_m: float, direction: int) -> tuple[float, float]:
    """Centre of the turning circle of radius `radius_m` tangent to `pose`, on its left
    (direction +1) or right (−1)."""
    x, y, psi = pose
    return (x - direction * radius_m * math.sin(psi), y + direction * radius_m * math.cos(psi))


def dubins_condition(center_start_xy: Sequence[float], center_goal_xy: Sequence[float],
                     r_start_m: float, r_goal_m: float) -> bool:
    """Eq. 4.2.4: ‖ω_g − ω_s‖ ≥ r₁ + r₂ (the circles are apart, so every CSC tangent exists).

    It is the existence condition of the belt words (LSR, RSL: inner tangents); the pulley
    words (LSL, RSR) need only ‖ω_g − ω_s‖ ≥ |r₁ − r₂| (`csc_unequal` tests that).
    """
    dist = math.hypot(center_goal_xy[0] - center_start_xy[0],
                      center_goal_xy[1] - center_start_xy[1])
    return dist >= r_start_m + r_goal_m


def csc_unequal(start: Sequence[float], goal: Sequence[float], r_start_m: float,
                r_goal_m: float, word: Word) -> DubinsPath | None:
    """The CSC path of one word with radius r₁ at the start and r₂ at the goal (Table 2).

    Derivation (our own, equivalent to Table 2's point sequences): give each circle a signed
    radius ρ = +r for a left (counter-clockwise) turn, −r for a right one. A directed tangent
    with unit direction u touches circle i at Tᵢ = ωᵢ − ρᵢ·n, n = u rotated +90°. Requiring
    T₂ − T₁ = λu (λ ≥ 0, the straight length) gives D = ω₂ − ω₁ = (ρ₂ − ρ₁)n + λu, so
    D·n = ρ₂ − ρ₁ and λ = √(‖D‖² − (ρ₂ − ρ₁)²): the angle of n is
    arg(D) + acos((ρ₂ − ρ₁)/‖D‖) (the branch with λ ≥ 0). The word exists iff
    ‖D‖ ≥ |ρ₂ − ρ₁|: for LSR/RSL that is eq. 4.2.4, ‖D‖ ≥ r₁ + r₂ (eq. 4.2.1's φ is
    acos((r₁ + r₂)/‖D‖)); for LSL/RSR ‖D‖ ≥ |r₁ − r₂| (eq. 4.2.2). The arcs turn from the
    start heading to u and from u to the goal heading in their own directions.
    Returns None where the word does not exist.
    """
    r1 = _check_radius(r_start_m, "r_start_m")
    r2 = _check_radius(r_goal_m, "r_goal_m")
    s, g = _check_pose(start, "start"), _check_pose(goal, "goal")
    w = Word(word)
    if not w.is_csc:
        raise ValueError(f"unequal radii are defined for CSC words only, got {w.name}")
    k1, _, k2 = w.turns
    c1 = turn_center(s, r1, k1)
    c2 = turn_center(g, r2, k2)
    dx, dy = c2[0] - c1[0], c2[1] - c1[1]
    dist = math.hypot(dx, dy)
    drho = k2 * r2 - k1 * r1
    if dist < abs(drho) - 1e-12 * max(r1, r2) or dist == 0.0:
        return None
    cos_arg = max(-1.0, min(1.0, drho / dist))
    psi_u = math.atan2(dy, dx) + math.acos(cos_arg) - math.pi / 2.0
    lam = math.sqrt(max(dist * dist - drho * drho, 0.0))
    sweep1 = _mod2pi(k1 * (psi_u - s[2]))
    sweep2 = _mod2pi(k2 * (g[2] - psi_u))
    return _build(s, g, w, (r1 * sweep1, lam, r2 * sweep2), (r1, math.inf, r2))


def shortest_unequal(start: Sequence[float], goal: Sequence[float], r_start_m: float,
                     r_goal_m: float) -> DubinsPath:
    """The shortest of the four CSC words with radius r₁ at the start and r₂ at the goal.

    The pulley words always exist when the circles are distinct, so a path is always found
    except for coincident circles with r₁ ≠ r₂ (then ValueError names the poses).
    """
    cands = [p for w in CSC_WORDS
             if (p := csc_unequal(start, goal, r_start_m, r_goal_m, w)) is not None]
    if not cands:
        raise ValueError(f"no CSC path between {tuple(start)} and {tuple(goal)} with radii "
                         f"{r_start_m} m and {r_goal_m} m")
    return min(cands, key=lambda p: p.length_m)
