"""Session-2 improvements of the DDRRT (issue 5): the lateral SDR window with the sight
breach on a long thin cell of the Jacksboro map, path shortening, and fewer checks."""

from __future__ import annotations

import time

import numpy as np
import pytest

from planning import experiments as ex
from planning.ddrrt import DDRRT, EventKind
from planning.ddrrt.routing import RoutesRouter
from planning.protocols import PlanStatus


@pytest.fixture(scope="module")
def jacksboro() -> ex.Case:
    return ex.jacksboro_case()


def _solve(case: ex.Case, seed: int, **over: object):  # type: ignore[no-untyped-def]
    return DDRRT(case.sta_map, case.world(), case.ddrrt_params(**over), seed=seed,
                 router=RoutesRouter(case.sta_map)).solve(case.problem(), clock=time.perf_counter)


def test_jacksboro_case_is_one_thin_cell(jacksboro: ex.Case) -> None:
    from sta_maps.model import XL, XR

    (cell,) = jacksboro.route
    g = jacksboro.sta_map.cell_geom[cell]
    assert g[XR] - g[XL] < jacksboro.turn_radius_m  # narrower than one turn radius
    loc = jacksboro.sta_map.locate(np.array([[jacksboro.start.x_m, jacksboro.start.y_m],
                                             jacksboro.goal_xy]), jacksboro.layer)
    assert list(loc) == [cell, cell]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lateral_window_detours_in_layer_on_a_thin_cell(jacksboro: ex.Case, seed: int) -> None:
    res = _solve(jacksboro, seed)
    kinds = [e.kind for e in res.events]
    assert res.status is PlanStatus.EXACT
    assert EventKind.LAYER_CHANGE not in kinds and EventKind.REROUTE not in kinds
    assert res.layer == jacksboro.layer
    enter = next(e for e in res.events if e.kind is EventKind.ENTER_SDR)
    assert "lateral" in enter.detail
    assert res.path is not None
    dense = res.path.sample(5.0)
    assert np.allclose(dense[:, 2], jacksboro.start.alt_amsl_m)  # no climb
    assert jacksboro.truth_clearance_m(dense[:, :2]) >= jacksboro.radius_m - 1.0
    assert res.path.max_curvature_per_m <= 1.0 / jacksboro.turn_radius_m + 1e-9
    assert ex.curvature_ok(dense[:, :2], jacksboro.turn_radius_m)


def test_source_window_on_a_thin_cell_falls_back_to_a_layer_change(jacksboro: ex.Case) -> None:
    """The source's rule (window = the one shared cell) is kept as an option; on this case it
    spends SDR without a detour and leaves the layer (the weakness the lateral window fixes)."""
    outcomes = []
    for seed in range(3):
        res = _solve(jacksboro, seed, sdr_lateral=False, sdr_sight_breach=False)
        outcomes.append(EventKind.SDR_FAILED in [e.kind for e in res.events])
    assert all(outcomes)


def test_lateral_window_is_deterministic(jacksboro: ex.Case) -> None:
    a, b = _solve(jacksboro, 7), _solve(jacksboro, 7)
    assert a.status is b.status and a.checks == b.checks and a.samples == b.samples
    assert a.path is not None and b.path is not None
    np.testing.assert_array_equal(a.path.poses, b.path.poses)
