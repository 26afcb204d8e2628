"""The small planning vocabulary every planner and checker in Strata shares.

Modelled on OMPL's abstractions (validity checker, motion validator, problem, planner with a
polled termination condition), in Python protocols over numpy arrays:

- a `CollisionChecker` answers batched point / segment queries for the aircraft's safety
  sphere, in the local ENU frame (metres), optionally at a time (seconds) for moving
  intruders; it counts every query in `statistics()`;
- a `StopCondition` is polled by planners (built from an injected clock, never wall time
  inside the library);
- `PlanStatus` is the expected outcome of a planning call (an enum, not an exception).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

Clock = Callable[[], float]
"""A monotonic clock returning seconds; injected so tests and the SITL run in virtual time."""


@dataclass(frozen=True)
class CheckerStatistics:
    """Counts of validity queries (one state or one motion query counts one)."""

    point_checks: int
    segment_checks: int

    @property
    def checks(self) -> int:
        return self.point_checks + self.segment_checks


@runtime_checkable
class CollisionChecker(Protocol):
    """Batched validity queries against obstacles, for a safety sphere of radius `radius_m`.

    Points are (N, 3) arrays of x_m, y_m, alt_amsl_m; segments are two such arrays. `t_s`
    (N,) gives the time of each point (segments: of each end) for time-indexed obstacles such
    as predicted intruder positions; None means "static obstacles only".
    """

    radius_m: float

    def points_free(self, xyz: np.ndarray, t_s: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: True where the sphere centred at each point touches no obstacle."""
        ...

    def segments_free(self, a_xyz: np.ndarray, b_xyz: np.ndarray,
                      t0_s: np.ndarray | None = None,
                      t1_s: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: True where the sphere swept along each straight segment is free."""
        ...

    def statistics(self) -> CheckerStatistics:
        ...


class StopCondition(Protocol):
    """Polled by a planner between iterations; True means stop now and return the best."""

    def __call__(self) -> bool: ...


@dataclass
class Deadline:
    """A `StopCondition` true once `clock()` reaches `start + seconds` (or after `max_polls`)."""

    clock: Clock
    seconds: float
    max_polls: int | None = None

    def __post_init__(self) -> None:
        if self.seconds < 0:
            raise ValueError(f"deadline seconds must be ≥ 0, got {self.seconds}")
        self._end = self.clock() + self.seconds
        self._polls = 0

    def __call__(self) -> bool:
        self._polls += 1
        if self.max_polls is not None and self._polls > self.max_polls:
            return True
        return self.clock() >= self._end


def never_stop() -> bool:
    """A `StopCondition` that never fires (the planner's own budget bounds the work)."""
    return False


class PlanStatus(enum.Enum):
    """Outcome of a planning call (OMPL-like)."""

    EXACT = "exact"  # a collision-free path/continuation reaching the goal
    APPROXIMATE = "approximate"  # stopped early; best partial answer returned
    TIMEOUT = "timeout"  # stop condition fired with nothing usable
    INVALID_START = "invalid_start"
    INVALID_GOAL = "invalid_goal"
    REROUTE = "reroute"  # DDRRT: SDR failed, a new cell route is requested/chosen
    LAYER_CHANGE = "layer_change"  # DDRRT: route continues on another layer
    NO_SOLUTION = "no_solution"  # nothing on any layer: the daemon must fall back
