"""The contact monitor: does a sensed obstacle or an intruder threaten the legs ahead?

This is the daemon's PDR watch of issue 6 ("NOMINAL: following the mission, PDR watching
the next legs against contacts"): obstacle points closer than the safety radius to the
polyline from the aircraft through the next waypoints (up to a look-ahead distance), or an
intruder track whose closest approach (eqs. 2.4.4–2.4.5) falls inside r_safe within the
look-ahead time. Vectorised over points and legs (numpy), pure.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from daemon.contacts import Track


def points_to_polyline_m(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(N,) 3-D distance from each point (N, 3) to a polyline (M ≥ 2, 3)."""
    if len(points) == 0:
        return np.zeros(0)
    a = polyline[:-1][None, :, :]
    ab = (polyline[1:] - polyline[:-1])[None, :, :]
    ap = points[:, None, :] - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


def legs_ahead(position: np.ndarray, route: Sequence[Sequence[float]],
               lookahead_m: float) -> np.ndarray:
    """The polyline from `position` through `route`, cut at `lookahead_m` of length."""
    pts = [np.asarray(position, dtype=float)]
    left = lookahead_m
    for wp in route:
        nxt = np.asarray(wp, dtype=float)
        seg = float(np.linalg.norm(nxt - pts[-1]))
        if seg >= left:
            pts.append(pts[-1] + (nxt - pts[-1]) * (left / max(seg, 1e-9)))
            break
        pts.append(nxt)
        left -= seg
    if len(pts) == 1:
        pts.append(pts[0].copy())
    return np.array(pts)


def threat_reason(position: np.ndarray, route: Sequence[Sequence[float]],
                  obstacles: np.ndarray, tracks: Sequence[Track], *, r_safe_m: float,
                  lookahead_m: float, lookahead_s: float,
                  obstacle_clearance_m: float | None = None) -> str | None:
    """Why the legs ahead are threatened, or None. Obstacle points count within
    `obstacle_clearance_m` (default `r_safe_m`), intruders by their CPA against `r_safe_m`."""
    clearance = r_safe_m if obstacle_clearance_m is None else obstacle_clearance_m
    poly = legs_ahead(position, route, lookahead_m)
    if len(obstacles):
        d = points_to_polyline_m(np.asarray(obstacles, dtype=float).reshape(-1, 3), poly)
        hit = d < clearance
        if hit.any():
            return f"{int(hit.sum())} obstacle point(s) within {clearance:.0f} m of the legs " \
                   f"ahead (closest {float(d.min()):.0f} m)"
    for tr in tracks:
        cpa = tr.cpa
        if cpa is None:
            continue
        if cpa.range_m < r_safe_m or (0 <= cpa.tau_s <= lookahead_s and
                                      cpa.miss_distance_m < r_safe_m):
            return f"intruder {tr.key}: CPA {cpa.miss_distance_m:.0f} m in {cpa.tau_s:.1f} s"
    return None
