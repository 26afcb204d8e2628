"""Punctual Dispersion Reduction: the adaptive goal bias and the waypoint sequence (source
V-2-2, VI-1 B1–B3, Figures 41–44).

- B1: the bias toward the next waypoint starts at 100 %.
- B2: every extension that collides lowers it by 10 %; every collision-free extension raises
  it by 10 % (the source's example: 100 → 90 → 80 → 70 → 60 → 50 after five collisions, then
  60 and 70 after two free extensions). Held in integer percent so that “≤ 50 %” is exact.
- B3: at or below 50 % the DDRRT switches to SDR.
- Figure 42/43: a waypoint found obstructed invalidates the rest of its sequence; only the
  final goal is kept (`CorruptionPolicy.KEEP_GOAL`). The source's counter-example of Figure 42
  (skip only the obstructed waypoint) is kept as `CorruptionPolicy.SKIP_WAYPOINT` to reproduce
  it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class BiasRule:
    """Parameters of the adaptive goal bias, in integer percent."""

    start_pct: int = 100
    step_pct: int = 10
    min_pct: int = 0
    max_pct: int = 100
    sdr_threshold_pct: int = 50

    def __post_init__(self) -> None:
        if not 0 <= self.min_pct <= self.start_pct <= self.max_pct <= 100:
            raise ValueError(f"bias bounds must satisfy 0 ≤ min ≤ start ≤ max ≤ 100: {self}")
        if self.step_pct <= 0:
            raise ValueError(f"bias step must be > 0 %, got {self.step_pct}")


@dataclass(frozen=True)
class AdaptiveBias:
    """The PDR goal bias (percent) and its run counters."""

    pct: int = 100
    consecutive_collisions: int = 0
    consecutive_free: int = 0
    rule: BiasRule = BiasRule()

    @classmethod
    def start(cls, rule: BiasRule = BiasRule()) -> AdaptiveBias:
        return cls(rule.start_pct, 0, 0, rule)

    def on_collision(self) -> AdaptiveBias:
        """−step % (B2), floored at min."""
        return replace(self, pct=max(self.rule.min_pct, self.pct - self.rule.step_pct),
                       consecutive_collisions=self.consecutive_collisions + 1,
                       consecutive_free=0)

    def on_free(self) -> AdaptiveBias:
        """+step % (B2), capped at max."""
        return replace(self, pct=min(self.rule.max_pct, self.pct + self.rule.step_pct),
                       consecutive_collisions=0, consecutive_free=self.consecutive_free + 1)

    @property
    def fraction(self) -> float:
        return self.pct / 100.0

    @property
    def switch_to_sdr(self) -> bool:
        """B3: at or below the threshold (50 %) the DDRRT leaves PDR."""
        return self.pct <= self.rule.sdr_threshold_pct

    def goal_directed(self, draw: float) -> bool:
        """The source's partition [0, N[ ∪ [N, 1]: a draw below the bias picks the waypoint."""
        return draw < self.fraction


class CorruptionPolicy(enum.Enum):
    """What an obstructed waypoint does to the rest of its sequence."""

    KEEP_GOAL = "keep_goal"  # Figure 43: drop the sequence, keep the final goal (default)
    SKIP_WAYPOINT = "skip_waypoint"  # Figure 42: skip only the obstructed one (worse)


@dataclass(frozen=True)
class WaypointSequence:
    """The waypoints the PDR follows; `active` indexes the next one, the last is the goal.

    `corrupted` lists the indices found obstructed (for logs and plots).
    """

    points: np.ndarray  # (N, 2) x_m, y_m, the last being the goal
    active: int = 0
    corrupted: tuple[int, ...] = ()
    dropped: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        pts = np.atleast_2d(np.asarray(self.points, float))
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
            raise ValueError(f"waypoints must be an (N ≥ 1, 2) array, got {pts.shape}")
        object.__setattr__(self, "points", pts)

    @property
    def goal_index(self) -> int:
        return int(self.points.shape[0] - 1)

    @property
    def target(self) -> np.ndarray:
        return self.points[self.active]

    @property
    def at_goal(self) -> bool:
        return self.active == self.goal_index

    def advance(self) -> WaypointSequence:
        """The active waypoint was reached: move to the next one not dropped (or stay on the
        goal)."""
        nxt = self.active + 1
        while nxt < self.goal_index and nxt in self.dropped:
            nxt += 1
        return replace(self, active=min(nxt, self.goal_index))

    def corrupt(self, index: int, policy: CorruptionPolicy = CorruptionPolicy.KEEP_GOAL
                ) -> WaypointSequence:
        """Waypoint `index` is obstructed. KEEP_GOAL: every intermediate waypoint from `index`
        on is dropped and the goal becomes active; SKIP_WAYPOINT: only `index` is dropped."""
        if not 0 <= index <= self.goal_index:
            raise ValueError(f"waypoint index {index} outside 0..{self.goal_index}")
        corrupted = (*self.corrupted, index)
        if index == self.goal_index:
            return replace(self, corrupted=corrupted)
        if policy is CorruptionPolicy.KEEP_GOAL:
            dropped = tuple(sorted(set(self.dropped) | set(range(index, self.goal_index))))
            return replace(self, active=self.goal_index, corrupted=corrupted, dropped=dropped)
        dropped = tuple(sorted({*self.dropped, index}))
        seq = replace(self, corrupted=corrupted, dropped=dropped)
        if seq.active == index:
            seq = seq.advance()
        return seq

    def remaining(self) -> np.ndarray:
        """(M, 2) waypoints still to fly, the active one first."""
        keep = [i for i in range(self.active, self.goal_index + 1) if i not in self.dropped]
        return self.points[keep]
