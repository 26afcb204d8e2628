"""Baselines on the DDRRT's interface (issue 5): naive and goal-biased RRT (source V-1-1,
Figures 34–36) and OMPL 2.0.1 planners (RRT, RRTConnect, RRT*, Syclop), all on the same
shared collision world, start, goal and sample budget, returning `PlannerRun` records."""

from planning.baselines.common import PlannerRun, flyable, menger_curvature

__all__ = ["PlannerRun", "flyable", "menger_curvature"]
