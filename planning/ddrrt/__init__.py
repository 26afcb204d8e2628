"""The DDRRT real-time planner (source V-2, VI-1 B1–B6, Appendix A).

Public API: `DDRRT(sta_map, checker, params, seed).solve(problem, stop) -> PlanResult`, with
`PlanProblem`, `AircraftState`, `DdrrtParams`; the rule modules `sampling` (eq. 4.3.1 and the
area-uniform sampler), `pdr` (adaptive bias, corrupted sequences), `sdr` (Appendix A
scheduling), `budget` (B4/B5), `routing` (reroute and layer-change queries), `nomap` (V-3-6).
"""

from planning.ddrrt.planner import (
    DDRRT,
    AircraftState,
    DdrrtParams,
    Event,
    EventKind,
    Mode,
    PlannerState,
    PlanProblem,
    PlanResult,
    RandomRegion,
)

__all__ = [
    "DDRRT",
    "AircraftState",
    "DdrrtParams",
    "Event",
    "EventKind",
    "Mode",
    "PlanProblem",
    "PlanResult",
    "PlannerState",
    "RandomRegion",
]
