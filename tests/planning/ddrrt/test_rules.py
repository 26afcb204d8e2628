"""Each DDRRT rule on its own: samplers (eq. 4.3.1), bias steps (B1/B2), the 50 % switch (B3),
the budget formula with the source's examples (B4), Appendix A's scheduling, corrupted
sequences (Figure 42/43)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planning.ddrrt.budget import compute_sdr_budget, sdr_branch_budget
from planning.ddrrt.pdr import AdaptiveBias, BiasRule, CorruptionPolicy, WaypointSequence
from planning.ddrrt.sampling import (
    SamplerKind,
    area_uniform_map,
    bilinear_map,
    in_cell,
    in_cells,
    map_one,
    sample_region,
    shape_functions,
)
from planning.ddrrt.sdr import SdrAction, SdrOutcome, SdrSchedule
from sta_maps.model import trapezoid_polygons

CELL = np.array([0.0, 100.0, 0.0, 10.0, 20.0, 120.0])  # narrow left, wide right


def test_shape_functions_partition_unity_and_hit_vertices() -> None:
    xi, eta = np.random.default_rng(1).uniform(-1, 1, (2, 50))
    assert np.allclose(shape_functions(xi, eta).sum(axis=1), 1.0)
    corners = shape_functions(np.array([-1, 1, 1, -1]), np.array([-1, -1, 1, 1]))
    assert np.allclose(corners, np.eye(4))


def test_bilinear_maps_the_source_quadrilateral_figure_33() -> None:
    # Figure 33 uses v1=(3,4), v2=(7,3), v3=(6,7), v4=(3,6); our cells have vertical sides, so
    # check the general formula directly and the unit-square corners on a cell.
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]])
    pts = bilinear_map(uv, CELL)
    assert np.allclose(pts[:4], [[0, 0], [100, 20], [100, 120], [0, 10]])
    assert np.allclose(pts[4], [50, 0.25 * (0 + 20 + 120 + 10)])


@pytest.mark.parametrize("kind", list(SamplerKind))
def test_samples_stay_inside_the_cell(kind: SamplerKind) -> None:
    rng = np.random.default_rng(2)
    pts, _ = sample_region(rng, CELL[None], 2000, kind)
    poly = trapezoid_polygons(CELL[None])[0]
    assert shapely.contains_xy(shapely.buffer(poly, 1e-6), pts[:, 0], pts[:, 1]).all()
    assert in_cells(pts, CELL[None]).all()


def test_area_uniform_is_uniform_and_bilinear_is_not() -> None:
    rng = np.random.default_rng(3)
    uv = rng.random((40_000, 2))
    left = lambda p: (p[:, 0] < 50).mean()  # noqa: E731
    # Heights: 10 m at x = 0, 55 m at x = 50, 100 m at x = 100 → left half 1625 of 5500 m².
    expected = 50 * (10 + 55) / 2 / (100 * (10 + 100) / 2)
    assert abs(left(area_uniform_map(uv, CELL)) - expected) < 0.01
    assert abs(left(bilinear_map(uv, CELL)) - 0.5) < 0.01  # uniform in x, not in area


def test_scalar_fast_paths_agree_with_vectorised() -> None:
    uv = np.random.default_rng(4).random((200, 2))
    for kind in SamplerKind:
        vec = bilinear_map(uv, CELL) if kind is SamplerKind.BILINEAR else \
            area_uniform_map(uv, CELL)
        sca = np.array([map_one(u, v, CELL, kind) for u, v in uv])
        assert np.allclose(vec, sca)
        assert all(in_cell(x, y, CELL, 1e-9) for x, y in sca)
    assert not in_cell(50.0, 80.0, CELL)  # above the top edge at x = 50 (y_top = 65)


def test_bias_steps_follow_the_source_example() -> None:
    b = AdaptiveBias.start()
    assert b.pct == 100 and not b.switch_to_sdr
    seen = []
    for _ in range(5):
        b = b.on_collision()
        seen.append(b.pct)
    assert seen == [90, 80, 70, 60, 50]
    assert b.switch_to_sdr and b.consecutive_collisions == 5
    b = b.on_free()
    assert b.pct == 60 and not b.switch_to_sdr
    assert b.on_free().pct == 70
    top = AdaptiveBias.start()
    assert top.on_free().pct == 100  # capped
    low = AdaptiveBias(0, rule=BiasRule())
    assert low.on_collision().pct == 0  # floored


def test_switch_happens_exactly_at_fifty_percent() -> None:
    b = AdaptiveBias.start()
    for _ in range(4):
        b = b.on_collision()
    assert b.pct == 60 and not b.switch_to_sdr
    assert b.on_collision().switch_to_sdr


def test_goal_directed_partition() -> None:
    b = AdaptiveBias(70)
    assert b.goal_directed(0.0) and b.goal_directed(0.6999)
    assert not b.goal_directed(0.7) and not b.goal_directed(0.99)
    assert not AdaptiveBias(0).goal_directed(0.0)


def test_budget_formula_reproduces_the_source_examples() -> None:
    # Figures 47–52: 18.6 % (printed rounded) of 2000 = 371; Figure 46: 17.75 % of 1997 = 354.
    assert sdr_branch_budget(2000, 0.1858 * 91_024_387, 91_024_387) == 371
    assert sdr_branch_budget(1997, 0.1775 * 91_024_387, 91_024_387) == 354
    assert sdr_branch_budget(2000, 0.25, 1.0) == 500  # exact products do not lose one
    assert sdr_branch_budget(2000, 2.0, 1.0) == 2000  # share capped at 100 %
    with pytest.raises(ValueError, match="layer_free_area_m2"):
        sdr_branch_budget(2000, 1.0, 0.0)


def test_budget_from_cells_and_disc_cap() -> None:
    areas = np.array([10_000.0, 30_000.0, 60_000.0, 900_000.0])
    b = compute_sdr_budget(areas, (1, 2), 1_000_000.0, 2000)
    assert b.window_area_m2 == 90_000.0 and b.branches == 180
    assert "180 branches" in b.describe()
    capped = compute_sdr_budget(areas, (1, 2), 1_000_000.0, 2000, radius_m=50.0)
    assert capped.disc_cap == 12 and capped.branches == 12  # ⌈90 000 / (π·50²)⌉


def test_appendix_a_schedule() -> None:
    s = SdrSchedule((3, 1, 9), budget=10)
    # New_tree_growth starts false: the first iteration grows in the current cell.
    assert s.action is SdrAction.GROW_CURRENT and s.current_cell == 3
    s = s.after_iteration(False)
    assert s.action is SdrAction.TRY_NEXT_CELL and s.next_cell == 1
    with pytest.raises(ValueError):
        SdrSchedule((3, 1), budget=5).after_iteration(True)  # nothing was scheduled
    s = s.after_iteration(True)  # a tree rooted in cell 1
    assert s.current_cell == 1 and s.trees_rooted == 1 and s.outcome is SdrOutcome.RUNNING
    assert s.action is SdrAction.TRY_NEXT_CELL and s.next_cell == 9
    s = s.after_iteration(True)
    assert s.current_cell == 9 and s.outcome is SdrOutcome.BREACHED
    assert s.action is SdrAction.GROW_CURRENT and not s.new_tree_growth  # I_seq = I_seq,max
    f = SdrSchedule((3, 1), budget=3)
    for _ in range(3):
        assert f.outcome is SdrOutcome.RUNNING
        f = f.after_iteration(False)
    assert f.outcome is SdrOutcome.FAILED and f.used == 3


def test_corrupted_waypoint_keeps_only_the_goal() -> None:
    seq = WaypointSequence(np.arange(16.0).reshape(8, 2))
    seq = seq.advance().advance()
    assert seq.active == 2
    bad = seq.corrupt(2)
    assert bad.at_goal and bad.active == 7
    assert np.allclose(bad.remaining(), [[14.0, 15.0]])
    assert bad.dropped == (2, 3, 4, 5, 6) and bad.corrupted == (2,)


def test_skip_waypoint_policy_reproduces_figure_42() -> None:
    seq = WaypointSequence(np.arange(16.0).reshape(8, 2)).advance().advance()
    skip = seq.corrupt(2, CorruptionPolicy.SKIP_WAYPOINT)
    assert skip.active == 3 and skip.dropped == (2,)
    assert skip.remaining().shape == (5, 2)


def test_waypoint_sequence_validates() -> None:
    with pytest.raises(ValueError):
        WaypointSequence(np.zeros((0, 2)))
    with pytest.raises(ValueError):
        WaypointSequence(np.zeros((3, 2))).corrupt(5)
