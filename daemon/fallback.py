"""Choosing a safe fallback (issue 6 "FALLBACK (loiter in the last safe cell / climb /
RTL)"; seed VI-1: when B1–B6 find no solution the aircraft must hold somewhere safe).

A fixed-wing aircraft cannot stop: "loiter where it is" sweeps a circle of the autopilot's
loiter radius (ArduPlane WP_LOITER_RAD, enlarged to what the bank limit allows) around the
point where the mode was entered — and that circle can cross the obstacle that caused the
fallback. `choose_fallback` therefore searches loiter circles and keeps the first that is
clear:

- centres, in order: the current position (plain LOITER), the two circles tangent to the
  current course (the aircraft is already on them), points back along the flown track
  (airspace the aircraft has just flown through), and the centres of the free cells the
  aircraft and its recent track are in (C_safe, the last safe cells);
- explored airspace only: every point of a candidate circle, and of the transit to it, must
  lie within `EXPLORED_FACTOR` × R of the recent flown track (current position included).
  An obstacle the map does not know is only known where the sensors have looked; a free
  cell's centre kilometres ahead can be inside the very obstacle that caused the fallback
  (a `no_solution` loop-in flew a 2.5 km hidden dome's interior that way: the transit
  crossed unsensed parts of it);
- radii: the flown loiter radius R (≥ the minimum turn radius) and 1.5 R (a larger request
  is only kept when the circle at R around the same centre is clear as well: an autopilot
  that ignores the requested radius flies R);
- clear means (`LoiterChecker`): the circle (a 64-gon) and the straight transit from the
  aircraft to it are free in the collision world of the map's layers plus the sensed
  obstacle prisms (`planning.collision.CollisionWorld`, which inflates everything by its
  safety radius r — the "radius + r margin" of the issue), or, without a map, clear of the
  prisms by r (a transit that starts inside an obstacle's clearance — the aircraft turned
  into it — is checked from its first free point: leaving is all the aircraft can do); and
  every predicted intruder (constant velocity over `horizon_s`) stays
  beyond r_safe of every point of the circle, and of the transit at the instants it is
  flown (at the airspeed).

If no loiter circle is clear, a climb by `climb_m` over the best centres is tried (the
circle at the higher altitude must be free in the layer there: above the map's airspace is
not free; the transit is checked flat at the aircraft's altitude, as the climb may not have
begun on the way); if that fails too, RTL. With `FallbackKind.CLIMB` the climb is tried first,
with RTL only RTL. Pure given its inputs; vectorised with numpy.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from daemon.supervisor import FallbackKind

RING_VERTICES = 64
INTRUDER_HORIZON_S = 90.0
INTRUDER_STEP_S = 2.0
TRACK_CENTRES = 4  # centres back along the flown track, at k × R for k = 1..4
CELL_CENTRES = 6
RADIUS_FACTORS = (1.0, 1.5)
# Explored airspace: a circle (and the transit to it) must stay within this many flown loiter
# radii of the aircraft's recent track — airspace its sensors have swept. 2.6 keeps the
# tangent circles at 1.5 R (whose far side is 2.5 R out) and refuses far cell centres.
EXPLORED_FACTOR = 2.6


class FallbackChoice(enum.Enum):
    LOITER = "loiter"
    CLIMB = "climb"
    RTL = "rtl"


@dataclass(frozen=True)
class LoiterCircle:
    """A loiter: centre (local x_m east, y_m north), altitude AMSL, radius (m)."""

    x_m: float
    y_m: float
    alt_amsl_m: float
    radius_m: float

    def ring(self, n: int = RING_VERTICES, radius_m: float | None = None) -> np.ndarray:
        """(n + 1, 3) closed polygon of the circle."""
        r = self.radius_m if radius_m is None else radius_m
        a = np.linspace(0.0, 2.0 * math.pi, n + 1)
        return np.column_stack([self.x_m + r * np.cos(a), self.y_m + r * np.sin(a),
                                np.full(n + 1, self.alt_amsl_m)])

    def point_ahead(self, x_m: float, y_m: float, arc_m: float, clockwise: bool = True
                    ) -> tuple[float, float, float]:
        """(x_m, y_m, course_rad math convention) `arc_m` ahead on the circle from the
        point nearest (x, y), flying clockwise (ArduPlane's default) or not."""
        a0 = math.atan2(y_m - self.y_m, x_m - self.x_m)
        sign = -1.0 if clockwise else 1.0
        a = a0 + sign * arc_m / max(self.radius_m, 1.0)
        px = self.x_m + self.radius_m * math.cos(a)
        py = self.y_m + self.radius_m * math.sin(a)
        course = a + sign * math.pi / 2.0
        return px, py, math.atan2(math.sin(course), math.cos(course))


@dataclass(frozen=True)
class FallbackPlan:
    """What to command: a loiter or climb circle (centre, altitude, radius) or RTL."""

    choice: FallbackChoice
    circle: LoiterCircle | None
    reason: str
    candidates_checked: int


class LoiterChecker:
    """Is a loiter circle (and the transit to it) clear? See the module docstring.

    `world`: a `CollisionWorld` (map layers + sensed prisms), or None without a map; then
    `prisms` (`daemon.obstacles.ObstaclePrism`) are checked with the margin `margin_m`.
    `intruders`: ((x, y, alt), (vx, vy, vz)) now, local SI.
    """

    def __init__(self, world: Any = None, *, prisms: Sequence[Any] = (),
                 intruders: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
                 r_safe_m: float = 463.0, margin_m: float = 15.0,
                 horizon_s: float = INTRUDER_HORIZON_S, airspeed_mps: float = 30.0) -> None:
        self._airspeed_mps = max(float(airspeed_mps), 1.0)
        self._intruder_p = np.array([i[0] for i in intruders], dtype=float).reshape(-1, 3)
        self._intruder_v = np.array([i[1] for i in intruders], dtype=float).reshape(-1, 3)
        self._world = world
        self._prisms = tuple(prisms)
        self._margin_m = float(margin_m)
        self._r_safe_m = float(r_safe_m)
        if intruders:
            t = np.arange(0.0, horizon_s + 1e-9, INTRUDER_STEP_S)
            p = np.array([i[0] for i in intruders], dtype=float)
            v = np.array([i[1] for i in intruders], dtype=float)
            self._intruder_pts = (p[:, None, :] + t[None, :, None] * v[:, None, :]
                                  ).reshape(-1, 3)
        else:
            self._intruder_pts = np.zeros((0, 3))
        self.checked = 0

    def polyline_clear(self, xyz: np.ndarray, *, timed: bool = False) -> str | None:
        """None if the polyline (N ≥ 2, 3) is clear, else why not. `timed`: the polyline is
        flown from now at the airspeed (a transit), and intruders are compared at the same
        instants; otherwise (a loiter circle, flown for the whole horizon) with every
        predicted position."""
        self.checked += 1
        a, b = xyz[:-1], xyz[1:]
        if self._world is not None:
            free = self._world.segments_free(a, b)
            if not bool(np.all(free)):
                return f"{int((~free).sum())} segment(s) blocked in the collision world"
        else:
            line = shapely.LineString(xyz[:, :2])
            for pr in self._prisms:
                if pr.z_lo_m - self._margin_m <= float(xyz[:, 2].max()) and \
                        float(xyz[:, 2].min()) <= pr.z_hi_m + self._margin_m and \
                        shapely.distance(line, pr.footprint) <= self._margin_m:
                    return "crosses a sensed obstacle prism"
        if timed and len(self._intruder_p):
            seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
            s_m = np.concatenate([[0.0], np.cumsum(seg)])
            s_q = np.arange(0.0, s_m[-1] + 1e-9, 10.0)
            own = np.column_stack([np.interp(s_q, s_m, xyz[:, k]) for k in range(3)])
            t = s_q / self._airspeed_mps
            them = self._intruder_p[:, None, :] + t[None, :, None] * self._intruder_v[:, None, :]
            d_min = float(np.linalg.norm(them - own[None], axis=-1).min())
            if d_min < self._r_safe_m:
                return f"within {d_min:.0f} m of an intruder on the way (r_safe " \
                       f"{self._r_safe_m:.0f} m)"
        elif len(self._intruder_pts):
            d = _points_to_polyline(self._intruder_pts, xyz)
            if float(d.min()) < self._r_safe_m:
                return f"within {d.min():.0f} m of a predicted intruder (r_safe " \
                       f"{self._r_safe_m:.0f} m)"
        return None

    def circle_clear(self, circle: LoiterCircle, from_xyz: Sequence[float],
                     flown_radius_m: float) -> str | None:
        """None if the transit from `from_xyz` and the circle are clear (and, for a
        requested radius above `flown_radius_m`, the circle at that radius too)."""
        p = np.asarray(from_xyz, dtype=float)
        radii = sorted({circle.radius_m, flown_radius_m})
        for r in radii:
            ring = circle.ring(radius_m=r)
            why = self.polyline_clear(ring)
            if why is not None:
                return f"circle r={r:.0f} m: {why}"
        d = p[:2] - np.array([circle.x_m, circle.y_m])
        dist = float(np.linalg.norm(d))
        r = min(radii)
        if dist > 1.0:
            u = d / dist
            # flat at the aircraft's altitude: a climb may not have begun on the way there
            entry = np.array([circle.x_m + u[0] * r, circle.y_m + u[1] * r, p[2]])
            if abs(dist - r) > 1.0:
                start = self._first_free(p, entry)
                if start is None:
                    return "transit: no free point on it"
                if float(np.linalg.norm(entry - start)) > 1.0:
                    why = self.polyline_clear(np.vstack([start, entry]), timed=True)
                    if why is not None:
                        return f"transit: {why}"
        else:  # the aircraft is at the centre: it flies out to the circle on its course
            pass
        return None


    def _first_free(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """`a` if it is free, else the first free point on a→b (sampled every 10 m): an
        aircraft already inside a sensed obstacle's clearance can only leave it, so the
        transit is checked from where it is out."""
        n = max(2, int(np.linalg.norm(b - a) / 10.0) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        if self._world is not None:
            free = self._world.points_free(pts)
        else:
            free = np.ones(n, dtype=bool)
            for pr in self._prisms:
                in_z = (pts[:, 2] >= pr.z_lo_m - self._margin_m) & \
                    (pts[:, 2] <= pr.z_hi_m + self._margin_m)
                near = shapely.distance(shapely.points(pts[:, :2]), pr.footprint) <= \
                    self._margin_m
                free &= ~(in_z & near)
        return pts[int(np.argmax(free))] if free.any() else None


def _points_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a = poly[:-1][None, :, :]
    ab = (poly[1:] - poly[:-1])[None, :, :]
    ap = points[:, None, :] - a
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1).min(axis=1)


def candidate_centres(position: Sequence[float], course_rad: float, track: np.ndarray,
                      radius_m: float, cell_centres: np.ndarray | None = None
                      ) -> list[tuple[str, float, float]]:
    """(label, x_m, y_m) loiter centres in the order they are tried (module docstring).
    `track` (M, ≥2): recent positions, oldest first; `course_rad` math convention."""
    x, y = float(position[0]), float(position[1])
    out = [("here", x, y)]
    ux, uy = math.cos(course_rad), math.sin(course_rad)
    out += [("tangent right", x + radius_m * uy, y - radius_m * ux),
            ("tangent left", x - radius_m * uy, y + radius_m * ux)]
    tr = np.asarray(track, dtype=float)
    if tr.ndim == 2 and len(tr) >= 2:
        pts = np.vstack([[x, y], tr[::-1, :2]])  # newest first: back along the track
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        for k in range(1, TRACK_CENTRES + 1):
            want = k * radius_m
            if want > s[-1]:
                break
            j = int(np.searchsorted(s, want))
            f = (want - s[j - 1]) / max(seg[j - 1], 1e-9)
            c = pts[j - 1] + f * (pts[j] - pts[j - 1])
            out.append((f"track -{want:.0f} m", float(c[0]), float(c[1])))
    if cell_centres is not None:
        for c in np.asarray(cell_centres, dtype=float).reshape(-1, 2)[:CELL_CENTRES]:
            out.append(("safe cell", float(c[0]), float(c[1])))
    return out


def choose_fallback(kind: FallbackKind, checker: LoiterChecker, *,
                    position: Sequence[float], course_rad: float, track: np.ndarray,
                    loiter_radius_m: float, min_turn_radius_m: float, climb_m: float,
                    cell_centres: np.ndarray | None = None) -> FallbackPlan:
    """The safest fallback of `kind` (module docstring). `position` (x_m, y_m, alt_amsl_m)
    local; `loiter_radius_m` the autopilot's loiter radius; `min_turn_radius_m`
    V²/(g tan φ_max)."""
    if kind is FallbackKind.RTL:
        return FallbackPlan(FallbackChoice.RTL, None, "configured: rtl", 0)
    x, y, alt = (float(v) for v in position)
    r_flown = max(loiter_radius_m, 1.1 * min_turn_radius_m)
    centres = candidate_centres((x, y), course_rad, track, r_flown, cell_centres)
    tr = np.asarray(track, dtype=float)
    flown = np.array([[x, y], [x, y]])
    if tr.ndim == 2 and len(tr) and tr.shape[1] >= 2:
        flown = np.vstack([tr[:, :2], flown])
    explored_m = EXPLORED_FACTOR * r_flown
    stages = [(FallbackChoice.LOITER, 0.0), (FallbackChoice.CLIMB, climb_m)]
    if kind is FallbackKind.CLIMB:
        stages.reverse()
    reasons = []
    for choice, dz in stages:
        for label, cx, cy in centres:
            for f in RADIUS_FACTORS:
                circle = LoiterCircle(cx, cy, alt + dz, f * r_flown)
                why = _unexplored(circle, (x, y), flown, explored_m)
                if why is None:
                    why = checker.circle_clear(circle, (x, y, alt), r_flown)
                if why is None:
                    return FallbackPlan(choice, circle, f"{choice.value} {label}, r "
                                        f"{circle.radius_m:.0f} m at {alt + dz:.0f} m: clear",
                                        checker.checked)
                if f == RADIUS_FACTORS[0] and label == "here":
                    reasons.append(f"{choice.value} here: {why}")
    return FallbackPlan(FallbackChoice.RTL, None, "no clear loiter or climb circle ("
                        + "; ".join(reasons) + "): RTL", checker.checked)


def _unexplored(circle: LoiterCircle, position_xy: Sequence[float], flown_xy: np.ndarray,
                explored_m: float) -> str | None:
    """None if the circle and the straight transit to it stay within `explored_m` of the
    flown track polyline `flown_xy` (M ≥ 2, 2); else why not."""
    ring = circle.ring(n=32)[:, :2]
    p = np.asarray(position_xy, dtype=float)[:2]
    c = np.array([circle.x_m, circle.y_m])
    transit = p + np.linspace(0.0, 1.0, 17)[:, None] * (c - p)
    d = _points_to_polyline(np.vstack([ring, transit]), flown_xy)
    worst = float(d.max())
    if worst > explored_m:
        return f"{worst:.0f} m from the flown track (explored airspace {explored_m:.0f} m)"
    return None


__all__ = ["FallbackChoice", "FallbackPlan", "LoiterChecker", "LoiterCircle",
           "candidate_centres", "choose_fallback"]
