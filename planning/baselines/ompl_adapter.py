"""OMPL 2.0.1 planners on the DDRRT's interface: RRT, RRTConnect, RRT* (geometric) and
SyclopRRT (control-based, decomposition-led: the closest published relative of the DDRRT).

All of them use the shared collision world through the same counted `LayerQueries`:

- state validity → one point query;
- motion validity (geometric planners) → one motion query on the exact motion: for the
  fixed-wing case the state space is OMPL's `DubinsStateSpace(R)` and the motion is the
  shortest Dubins path (sampled with `planning.dubins`, chords within the same sagitta
  tolerance as the DDRRT's arcs), so the returned paths are flyable by construction and no
  corner is cut between OMPL's discrete motion checks (DESIGN: OMPL's default 1 % spacing lets
  paths cut corners); holonomic: `RealVectorStateSpace(2)` and straight segments.
- Syclop propagates a Dubins-car control system (ẋ = V cos ψ, ẏ = V sin ψ, ψ̇ = u,
  |u| ≤ V/R) over a `GridDecomposition` of the domain; its validity checks are the state
  checks OMPL makes along every propagation step.

Budget: OMPL's samplers cannot be replaced from Python, so the sample budget is enforced
through the termination condition: geometric planners stop after `total_samples` motion
queries (for RRT exactly one per sample; RRTConnect and RRT* make ≥ 1 per sample, so they get
at most that many samples), Syclop after `syclop_check_factor × total_samples` state checks.
`samples` in the record is that count. A `stop` condition (deadline) is polled too.
Determinism: OMPL's global RNG is reseeded per run (`ompl.util.RNG.setSeed`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from planning.baselines.common import PlannerRun, resample_polyline
from planning.ddrrt.planner import PlanProblem
from planning.ddrrt.queries import LayerQueries
from planning.protocols import CollisionChecker, PlanStatus, StopCondition, never_stop

OMPL_PLANNERS = ("ompl_rrt", "ompl_rrtconnect", "ompl_rrtstar", "ompl_syclop")


@dataclass(frozen=True)
class OmplParams:
    """Parameters of an OMPL run (SI units)."""

    total_samples: int = 2000
    turn_radius_m: float | None = 250.0
    airspeed_mps: float = 30.0
    goal_tol_m: float = 60.0
    chord_tol_m: float = 1.0
    range_m: float | None = None  # None: OMPL's default (a fraction of the extent)
    syclop_cells: int = 16  # grid cells per side of Syclop's decomposition
    syclop_check_factor: int = 10
    time_indexed: bool = False


def _ompl() -> tuple[object, object, object, object]:
    from ompl import base as ob
    from ompl import control as oc
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    return ob, og, oc, ou


class OmplPlanner:
    """One OMPL planner (`kind` in `OMPL_PLANNERS`) over the shared collision world."""

    def __init__(self, kind: str, checker: CollisionChecker,
                 domain: tuple[float, float, float, float], params: OmplParams = OmplParams(),
                 seed: int = 0) -> None:
        if kind not in OMPL_PLANNERS:
            raise ValueError(f"unknown OMPL planner {kind!r}; one of {OMPL_PLANNERS}")
        self.name = kind
        self.checker = checker
        self.domain = domain
        self.params = params
        self.seed = int(seed)

    # ------------------------------------------------------------------ geometric
    def _motion_xy(self, a: tuple[float, float, float], b: tuple[float, float, float]
                   ) -> np.ndarray:
        r = self.params.turn_radius_m
        if not r:
            return np.array([a[:2], b[:2]])
        from planning import dubins

        spacing = min(math.sqrt(8.0 * self.params.chord_tol_m * r), 50.0)
        path = dubins.shortest(a, b, r)
        pts = path.sample(spacing)[:, :2]
        return pts if pts.shape[0] >= 2 else np.array([a[:2], b[:2]])

    def _invalid(self, problem: PlanProblem) -> PlannerRun | None:
        """Reject a blocked start or goal at once (OMPL would wait for valid goal samples)."""
        s0 = problem.start
        q = LayerQueries(self.checker, problem.layer, s0.alt_amsl_m, False)
        for status, (x, y) in ((PlanStatus.INVALID_START, (s0.x_m, s0.y_m)),
                               (PlanStatus.INVALID_GOAL, problem.goal_xy)):
            if not q.point(float(x), float(y)):
                return PlannerRun(self.name, status, None, math.nan, 0, 0, q.checks,
                                  np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
        return None

    def _ptc(self, ob: object, done: object, stop: StopCondition) -> object:
        """Termination: the budget, the caller's stop, or a poll cap (OMPL polls while it
        waits for goal samples, so a hopeless goal must not spin forever)."""
        polls = [0]
        cap = 200 * self.params.total_samples

        def fn() -> bool:
            polls[0] += 1
            return bool(done()) or stop() or polls[0] > cap  # type: ignore[operator]

        return ob.PlannerTerminationCondition(fn)  # type: ignore[attr-defined]

    def solve(self, problem: PlanProblem, stop: StopCondition = never_stop) -> PlannerRun:
        bad = self._invalid(problem)
        if bad is not None:
            return bad
        if self.name == "ompl_syclop":
            return self._solve_syclop(problem, stop)
        ob, og, _oc, ou = _ompl()
        p = self.params
        s0 = problem.start
        q = LayerQueries(self.checker, problem.layer, s0.alt_amsl_m, p.time_indexed)
        xmin, ymin, xmax, ymax = self.domain
        dubins_mode = bool(p.turn_radius_m)
        if dubins_mode:
            space = ob.DubinsStateSpace(float(p.turn_radius_m))
            bounds = ob.RealVectorBounds(2)
        else:
            space = ob.RealVectorStateSpace(2)
            bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, xmin)
        bounds.setHigh(0, xmax)
        bounds.setLow(1, ymin)
        bounds.setHigh(1, ymax)
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)

        def xyh(st: object) -> tuple[float, float, float]:
            if dubins_mode:
                return (st.getX(), st.getY(), st.getYaw())  # type: ignore[attr-defined]
            return (st[0], st[1], 0.0)  # type: ignore[index]

        si.setStateValidityChecker(lambda st: q.point(*xyh(st)[:2]))
        planner_self = self

        class _Motion(ob.MotionValidator):  # type: ignore[misc, name-defined]
            def checkMotion(self, s1: object, s2: object, *rest: object) -> bool:  # noqa: N802
                return q.motion(planner_self._motion_xy(xyh(s1), xyh(s2)))

        mv = _Motion(si)
        si.setMotionValidator(mv)
        si.setup()
        ou.RNG.setSeed(self.seed + 1)
        pdef = ob.ProblemDefinition(si)
        start = si.allocState()
        if dubins_mode:
            start.setX(s0.x_m)
            start.setY(s0.y_m)
            start.setYaw(s0.heading_rad)
        else:
            start[0], start[1] = s0.x_m, s0.y_m
        pdef.addStartState(start)
        gx, gy = (float(v) for v in problem.goal_xy)
        goal = ob.GoalStates(si)
        headings = np.linspace(-math.pi, math.pi, 8, endpoint=False) if dubins_mode else [0.0]
        for h in headings:
            g = si.allocState()
            if dubins_mode:
                g.setX(gx)
                g.setY(gy)
                g.setYaw(float(h))
            else:
                g[0], g[1] = gx, gy
            goal.addState(g)
        goal.setThreshold(p.goal_tol_m)
        pdef.setGoal(goal)
        cls = {"ompl_rrt": og.RRT, "ompl_rrtconnect": og.RRTConnect,
               "ompl_rrtstar": og.RRTstar}[self.name]
        planner = cls(si)
        if p.range_m is not None:
            planner.setRange(p.range_m)
        planner.setProblemDefinition(pdef)
        planner.setup()
        budget = p.total_samples
        planner.solve(self._ptc(ob, lambda: q.motion_checks >= budget, stop))
        exact = bool(pdef.hasExactSolution())
        path_xy = None
        length = math.nan
        if exact:
            sol = pdef.getSolutionPath()
            states = [xyh(sol.getState(i)) for i in range(sol.getStateCount())]
            if dubins_mode:
                from planning import dubins

                pieces = [dubins.shortest(a, b, float(p.turn_radius_m)).sample(5.0)[:, :2]
                          for a, b in itertools.pairwise(states)]
                path_xy = np.concatenate([pieces[0]] + [pc[1:] for pc in pieces[1:]]) \
                    if pieces else np.array([states[0][:2]])
            else:
                path_xy = resample_polyline(np.array([st[:2] for st in states]), 5.0)
            length = float(np.linalg.norm(np.diff(path_xy, axis=0), axis=1).sum())
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        nv = int(data.numVertices())
        fxy = np.array([xyh(data.getVertex(i).getState())[:2] for i in range(nv)]) \
            if nv else np.zeros((0, 2))
        return PlannerRun(
            planner=self.name, status=PlanStatus.EXACT if exact else PlanStatus.APPROXIMATE,
            path_xy=path_xy, length_m=length, samples=int(q.motion_checks), nodes=nv,
            checks=q.checks, forest_xy=fxy, forest_parent=np.full(nv, -1, dtype=np.int64))

    # ------------------------------------------------------------------ Syclop
    def _solve_syclop(self, problem: PlanProblem, stop: StopCondition) -> PlannerRun:
        ob, _og, oc, ou = _ompl()
        p = self.params
        s0 = problem.start
        q = LayerQueries(self.checker, problem.layer, s0.alt_amsl_m, p.time_indexed)
        xmin, ymin, xmax, ymax = self.domain
        space = ob.SE2StateSpace()
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, xmin)
        bounds.setHigh(0, xmax)
        bounds.setLow(1, ymin)
        bounds.setHigh(1, ymax)
        space.setBounds(bounds)
        v = p.airspeed_mps
        umax = v / p.turn_radius_m if p.turn_radius_m else 1.0
        cspace = oc.RealVectorControlSpace(space, 1)
        cb = ob.RealVectorBounds(1)
        cb.setLow(-umax)
        cb.setHigh(umax)
        cspace.setBounds(cb)
        si = oc.SpaceInformation(space, cspace)
        si.setStateValidityChecker(lambda st: q.point(st.getX(), st.getY()))

        def propagate(start: object, control: object, duration: float, result: object) -> None:
            u = control[0]  # type: ignore[index]
            x, y, h = start.getX(), start.getY(), start.getYaw()  # type: ignore[attr-defined]
            if abs(u) < 1e-9:
                result.setX(x + v * duration * math.cos(h))  # type: ignore[attr-defined]
                result.setY(y + v * duration * math.sin(h))  # type: ignore[attr-defined]
                result.setYaw(h)  # type: ignore[attr-defined]
            else:
                h1 = h + u * duration
                result.setX(x + v / u * (math.sin(h1) - math.sin(h)))  # type: ignore[attr-defined]
                result.setY(y - v / u * (math.cos(h1) - math.cos(h)))  # type: ignore[attr-defined]
                result.setYaw(math.atan2(math.sin(h1), math.cos(h1)))  # type: ignore[attr-defined]

        si.setStatePropagator(propagate)
        # one propagation step ≈ the chord tolerance of an arc at max turn rate
        step_s = max(0.2, min(2.0, math.sqrt(8.0 * p.chord_tol_m * (p.turn_radius_m or 50.0))
                              / v))
        si.setPropagationStepSize(step_s)
        si.setMinMaxControlDuration(1, 20)
        si.setup()

        class _Grid(oc.GridDecomposition):  # type: ignore[misc, name-defined]
            def project(self, st: object, coord: object) -> None:
                coord[0] = st.getX()  # type: ignore[index, attr-defined]
                coord[1] = st.getY()  # type: ignore[index, attr-defined]

            def sampleFullState(self, sampler: object, coord: object,  # noqa: N802
                                st: object) -> None:
                sampler.sampleUniform(st)  # type: ignore[attr-defined]
                st.setX(coord[0])  # type: ignore[index, attr-defined]
                st.setY(coord[1])  # type: ignore[index, attr-defined]

        grid = _Grid(p.syclop_cells, 2, bounds)
        ou.RNG.setSeed(self.seed + 1)
        pdef = ob.ProblemDefinition(si)
        start = si.allocState()
        start.setX(s0.x_m)
        start.setY(s0.y_m)
        start.setYaw(s0.heading_rad)
        pdef.addStartState(start)
        goal = ob.GoalStates(si)
        for h in np.linspace(-math.pi, math.pi, 8, endpoint=False):
            g = si.allocState()
            g.setX(float(problem.goal_xy[0]))
            g.setY(float(problem.goal_xy[1]))
            g.setYaw(float(h))
            goal.addState(g)
        goal.setThreshold(p.goal_tol_m)
        pdef.setGoal(goal)
        planner = oc.SyclopRRT(si, grid)
        planner.setProblemDefinition(pdef)
        planner.setup()
        budget = p.syclop_check_factor * p.total_samples
        status = planner.solve(self._ptc(ob, lambda: q.checks >= budget, stop))
        # control planners record their path as approximate in the problem definition even
        # when the status is exact; the status is what OMPL decided (the judge re-checks the
        # end against the goal tolerance independently)
        exact = "Exact" in str(status) or bool(pdef.hasExactSolution())
        path_xy = None
        length = math.nan
        if exact:
            sol = pdef.getSolutionPath()
            geo = sol.asGeometric()
            geo.interpolate()
            pts = np.array([[geo.getState(i).getX(), geo.getState(i).getY()]
                            for i in range(geo.getStateCount())])
            path_xy = pts
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            if math.dist(pts[-1], problem.goal_xy) > p.goal_tol_m:  # status said exact, but
                exact, path_xy, length = False, None, math.nan  # the path stops short
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        nv = int(data.numVertices())
        fxy = np.array([[data.getVertex(i).getState().getX(),
                         data.getVertex(i).getState().getY()] for i in range(nv)]) \
            if nv else np.zeros((0, 2))
        return PlannerRun(
            planner=self.name, status=PlanStatus.EXACT if exact else PlanStatus.APPROXIMATE,
            path_xy=path_xy, length_m=length, samples=int(q.point_checks), nodes=nv,
            checks=q.checks, forest_xy=fxy, forest_parent=np.full(nv, -1, dtype=np.int64),
            detail="SyclopRRT over a grid decomposition")
