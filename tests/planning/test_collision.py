"""Contract tests of the collision world, run over every planar backend.

Expected answers are derived independently of the code under test: from the distance of a
point / segment to the *raw* obstacle core (free iff distance > r), away from a thin band
around r where shapely's polygonal buffer differs from a true circle.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planning._collision_backends import BACKENDS
from planning._collision_gridmap import grid_sta_map
from planning.collision import CollisionWorld, Intruder
from planning.protocols import CollisionChecker

R = 20.0
DOMAIN = (0.0, 0.0, 1000.0, 600.0)
CORE_LOW = shapely.union_all([shapely.box(300, 200, 400, 400), shapely.box(600, 100, 700, 300),
                              shapely.Point(150, 450).buffer(60)])
CORE_HIGH = shapely.box(450, 250, 550, 350)
LOW = (100.0, 200.0)
HIGH = (200.0, 300.0)


@pytest.fixture(params=sorted(BACKENDS))
def world(request: pytest.FixtureRequest) -> CollisionWorld:
    return CollisionWorld.from_layers(DOMAIN, [(*LOW, CORE_LOW), (*HIGH, CORE_HIGH)], R,
                                      backend=request.param)


def _truth_points(core: shapely.Geometry, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(free, decidable): free iff distance to the core > R, decidable away from R ± 1 %."""
    d = shapely.distance(core, shapely.points(xy))
    return d > R, np.abs(d - R) > 0.01 * R


def _truth_segments(core: shapely.Geometry, a: np.ndarray, b: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    d = shapely.distance(core, shapely.linestrings(np.stack([a, b], axis=1)))
    return d > R, np.abs(d - R) > 0.01 * R


def test_world_is_a_collision_checker(world: CollisionWorld) -> None:
    assert isinstance(world, CollisionChecker)
    assert world.radius_m == R


def test_points_agree_with_distance_to_the_core(world: CollisionWorld) -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform([0, 0], [1000, 600], (20000, 2))
    for (lo, hi), core in ((LOW, CORE_LOW), (HIGH, CORE_HIGH)):
        z = np.full(len(xy), 0.5 * (lo + hi))
        got = world.points_free(np.column_stack([xy, z]))
        want, ok = _truth_points(core, xy)
        assert ok.sum() > 19000
        assert np.array_equal(got[ok], want[ok])
        assert 0.02 < (~got).mean() < 0.5  # both outcomes occur


def test_segments_agree_with_distance_to_the_core(world: CollisionWorld) -> None:
    rng = np.random.default_rng(2)
    a = rng.uniform([0, 0], [1000, 600], (5000, 2))
    b = np.clip(a + rng.normal(0, 150, a.shape), [0, 0], [1000, 600])
    z = np.full((len(a), 1), 150.0)
    got = world.segments_free(np.hstack([a, z]), np.hstack([b, z]))
    want, ok = _truth_segments(CORE_LOW, a, b)
    assert np.array_equal(got[ok], want[ok])
    assert 0.1 < got.mean() < 0.9


def test_layer_api_matches_the_3d_api(world: CollisionWorld) -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform([0, 0], [1000, 600], (3000, 2))
    b = np.clip(a + rng.normal(0, 100, a.shape), [0, 0], [1000, 600])
    z = np.full((len(a), 1), 250.0)
    assert np.array_equal(world.layer_points_free(a, 1), world.points_free(np.hstack([a, z])))
    assert np.array_equal(world.layer_segments_free(a, b, 1),
                          world.segments_free(np.hstack([a, z]), np.hstack([b, z])))


def test_point_outside_the_domain_or_the_airspace_is_not_free(world: CollisionWorld) -> None:
    pts = np.array([[50, 50, 150], [-1, 50, 150], [50, 601, 150], [50, 50, 99],
                    [50, 50, 301], [50, 50, 200]])
    assert world.points_free(pts).tolist() == [True, False, False, False, False, True]


def test_layer_is_chosen_by_altitude(world: CollisionWorld) -> None:
    inside_low = [350.0, 300.0]  # in CORE_LOW only
    inside_high = [500.0, 300.0]  # in CORE_HIGH only
    pts = np.array([[*inside_low, 150], [*inside_low, 250], [*inside_high, 150],
                    [*inside_high, 250]])
    assert world.points_free(pts).tolist() == [False, True, True, False]


def test_climbing_segment_is_checked_in_every_layer_it_crosses(world: CollisionWorld) -> None:
    # Climbs from low into high; the high part crosses CORE_HIGH, the low part does not.
    a = np.array([[450.0, 300.0, 150.0]])
    b = np.array([[560.0, 300.0, 290.0]])
    assert not world.segments_free(a, b)[0]
    # The same planar track at low altitude only is free (it passes between the boxes).
    assert world.segments_free(a, b * [1, 1, 0] + [0, 0, 190])[0]
    # A segment leaving the mapped airspace is not free.
    assert not world.segments_free(np.array([[50.0, 50, 150]]), np.array([[60.0, 50, 350]]))[0]


def test_zero_length_segment_equals_the_point(world: CollisionWorld) -> None:
    rng = np.random.default_rng(4)
    p = np.column_stack([rng.uniform(0, 1000, 2000), rng.uniform(0, 600, 2000),
                         rng.uniform(100, 300, 2000)])
    assert np.array_equal(world.segments_free(p, p), world.points_free(p))


def test_sensed_obstacles_are_inflated_and_removable(world: CollisionWorld) -> None:
    p = np.array([[850.0, 500.0, 150.0], [850.0 + R * 0.9, 500.0, 150.0],
                  [850.0, 500.0, 250.0]])
    assert world.points_free(p).all()
    oid = world.add_obstacle(shapely.Point(850, 500).buffer(10), 100.0, 160.0)
    # Inside, within r of the footprint, and above the inflated z-range (160 + r < 250).
    assert world.points_free(p).tolist() == [False, False, True]
    assert world.points_free(np.array([[850.0, 500.0, 160 + 0.9 * R]]))[0] == np.False_
    assert world.segments_free(np.array([[800.0, 500.0, 150.0]]),
                               np.array([[900.0, 500.0, 150.0]]))[0] == np.False_
    # A segment that climbs over the prism's top clears it.
    assert world.segments_free(np.array([[800.0, 500.0, 200.0]]),
                               np.array([[900.0, 500.0, 220.0]]))[0]
    assert not world.layer_points_free(p[:1, :2], 0)[0]
    assert world.layer_points_free(p[:1, :2], 1)[0] == (HIGH[0] > 160 + R)
    world.remove_obstacle(oid)
    assert world.points_free(p).all()
    with pytest.raises(KeyError, match=oid):
        world.remove_obstacle(oid)


def test_boxes_and_ids(world: CollisionWorld) -> None:
    oid = world.add_box(800, 100, 900, 200, 0.0, 1000.0, id="tower")
    assert oid == "tower"
    with pytest.raises(ValueError, match="tower"):
        world.add_box(0, 0, 1, 1, 0, 1, id="tower")
    assert not world.points_free(np.array([[850.0, 150.0, 280.0]]))[0]
    assert [o.id for o in world.sensed_obstacles()] == ["tower"]
    world.clear_sensed()
    assert world.sensed_obstacles() == ()
    assert world.points_free(np.array([[850.0, 150.0, 280.0]]))[0]
    world.add_box(800, 100, 900, 200, 0.0, 1000.0, id="tower")  # the id is free again
    with pytest.raises(ValueError, match="empty"):
        world.add_box(5, 5, 5, 6, 0, 1)


def test_intruder_points_are_time_indexed(world: CollisionWorld) -> None:
    world.set_intruders([Intruder((900.0, 100.0, 150.0), (-10.0, 0.0, 0.0), 0.0, 50.0, "i1")])
    p = np.array([[800.0, 100.0, 150.0]])
    assert world.points_free(p)[0]  # static only
    assert world.points_free(p, np.array([0.0]))[0]  # intruder 100 m away at t=0
    assert not world.points_free(p, np.array([10.0]))[0]  # it arrives at t=10


def test_intruder_segment_uses_closest_approach(world: CollisionWorld) -> None:
    # Head-on: the intruder starts at x=1000 flying west at 10 m/s (r_safe 30 m).
    world.set_intruders([Intruder((1000.0, 300.0, 150.0), (-10.0, 0.0, 0.0), 0.0, 30.0)])
    a = np.array([[800.0, 300.0, 150.0]])
    b = np.array([[900.0, 300.0, 150.0]])
    t0, t1 = np.array([0.0]), np.array([10.0])
    # Each end is safe at its own time: 200 m apart at t=0 …
    assert world.points_free(a, t0)[0]
    # … yet flown east from t=0 to t=10 the two meet at x=900, t=10 (the segment's end).
    assert not world.segments_free(a, b, t0, t1)[0]
    # Flown slower (0→40 s, 2.5 m/s) they meet mid-segment where 800 + 2.5t = 1000 − 10t,
    # t = 16 s: both ends are far from the intruder, only the closest approach catches it.
    assert world.points_free(a, t0)[0] and world.points_free(b, np.array([40.0]))[0]
    assert not world.segments_free(a, b, t0, np.array([40.0]))[0]
    # Flown west, away from it, during one second: never closer than 290 m.
    assert world.segments_free(b, a, t0, np.array([1.0]))[0]
    # Without times the intruder is ignored (static obstacles only).
    assert world.segments_free(a, b)[0]


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 1000), st.floats(0, 600), st.floats(-50, 50), st.floats(-50, 50),
       st.floats(-30, 30), st.floats(-30, 30), st.floats(0.5, 30))
def test_intruder_cpa_matches_dense_sampling(x: float, y: float, vx: float, vy: float,
                                             ux: float, uy: float, dur: float) -> None:
    w = CollisionWorld.from_layers(DOMAIN, [(0.0, 1000.0, shapely.Polygon())], 0.0)
    w.set_intruders([Intruder((500.0, 300.0, 500.0), (vx, vy, 0.0), 0.0, 80.0)])
    a = np.array([[x, y, 500.0]])
    b = np.array([[x + ux * dur, y + uy * dur, 500.0]])
    b[:, :2] = np.clip(b[:, :2], [0, 0], [1000, 600])
    got = w.segments_free(a, b, np.array([0.0]), np.array([dur]))[0]
    s = np.linspace(0, 1, 4001)
    own = a + s[:, None] * (b - a)
    intr = np.array([500.0, 300.0, 500.0]) + np.outer(s * dur, [vx, vy, 0.0])
    dmin = np.linalg.norm(own - intr, axis=1).min()
    if abs(dmin - 80.0) > 0.5:  # dense sampling resolves the minimum to < 0.5 m here
        assert got == (dmin >= 80.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_backends_agree_and_segments_imply_their_samples(seed: int) -> None:
    rng = np.random.default_rng(seed)
    worlds = [CollisionWorld.from_layers(DOMAIN, [(*LOW, CORE_LOW)], R, backend=b)
              for b in sorted(BACKENDS)]
    a = np.column_stack([rng.uniform(0, 1000, 200), rng.uniform(0, 600, 200),
                         np.full(200, 150.0)])
    b = a.copy()
    b[:, :2] = np.clip(a[:, :2] + rng.normal(0, 200, (200, 2)), [0, 0], [1000, 600])
    answers = [w.segments_free(a, b) for w in worlds]
    for other in answers[1:]:
        assert np.array_equal(answers[0], other)
    # A free segment has every sample free.
    s = np.linspace(0, 1, 33)
    for i in np.flatnonzero(answers[0]):
        pts = a[i] + s[:, None] * (b[i] - a[i])
        assert worlds[0].points_free(pts).all()


def test_statistics_count_every_query(world: CollisionWorld) -> None:
    p = np.tile([10.0, 10.0, 150.0], (7, 1))
    world.points_free(p)
    world.segments_free(p[:3], p[:3] + np.array([10.0, 10.0, 0.0]))
    world.layer_points_free(np.zeros((5, 2)) + 10, 0)
    world.layer_segments_free(np.zeros((2, 2)) + 10, np.zeros((2, 2)) + 20, 0)
    s = world.statistics()
    assert (s.point_checks, s.segment_checks, s.layer_point_checks,
            s.layer_segment_checks) == (7, 3, 5, 2)
    assert s.checks == 10


def test_path_free_reports_the_first_blocked_segment(world: CollisionWorld) -> None:
    pts = np.array([[50.0, 100, 150], [250, 100, 150], [350, 300, 150], [500, 300, 150]])
    assert world.path_free(pts) == (False, 1)
    assert world.path_free(pts[:2]) == (True, -1)


def test_bad_arguments_are_rejected_with_the_value() -> None:
    with pytest.raises(ValueError, match="radius_m"):
        CollisionWorld.from_layers(DOMAIN, [], -1.0)
    with pytest.raises(ValueError, match="backend"):
        CollisionWorld.from_layers(DOMAIN, [], 1.0, backend="nope")
    w = CollisionWorld.from_layers(DOMAIN, [(*LOW, CORE_LOW)], R)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        w.points_free(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="layer 3"):
        w.layer_points_free(np.zeros((1, 2)), 3)


def test_world_from_an_sta_map_uses_its_inflation() -> None:
    blocked = np.zeros((6, 10), bool)
    blocked[2:4, 4:6] = True
    sta = grid_sta_map([(0.0, 100.0, blocked)], 100.0, params={"safety_radius_m": 25.0})
    w = CollisionWorld.from_map(sta)
    assert w.radius_m == 25.0
    # The map's obstacles are already inflated: the test is exact against them.
    pts = np.array([[450.0, 250.0, 50.0], [399.0, 250.0, 50.0], [401.0, 250.0, 50.0]])
    assert w.points_free(pts).tolist() == [False, True, False]
    # Every cell centroid is free; a larger radius buffers the difference.
    c = np.column_stack([sta.cell_centroid, np.full(sta.n_cells, 50.0)])
    assert w.points_free(c).all()
    w2 = CollisionWorld.from_map(sta, 35.0)
    assert w2.points_free(pts).tolist() == [False, False, False]


def test_a_sliver_between_layers_is_judged_in_both_not_a_gap() -> None:
    layers = [(100.0, 200.0, shapely.Polygon()), (200.1, 300.0, shapely.box(0, 0, 50, 50))]
    w = CollisionWorld.from_layers(DOMAIN, layers, R)
    assert w.points_free(np.array([[500.0, 300.0, 200.05]]))[0]
    assert not w.points_free(np.array([[40.0, 40.0, 199.5]]))[0]  # near the upper layer
    assert w.points_free(np.array([[40.0, 40.0, 150.0]]))[0]
    assert w.segments_free(np.array([[500.0, 300.0, 150.0]]), np.array([[600.0, 300.0, 250.0]]))[0]
    strict = CollisionWorld.from_layers(DOMAIN, layers, R, gap_tolerance_m=0.0)
    assert not strict.points_free(np.array([[500.0, 300.0, 200.05]]))[0]
    assert not strict.segments_free(np.array([[500.0, 300.0, 150.0]]),
                                    np.array([[600.0, 300.0, 250.0]]))[0]
    # The airspace's outer ends are not widened.
    assert not w.points_free(np.array([[500.0, 300.0, 99.9], [500.0, 300.0, 300.1]])).any()


def test_world_from_a_built_map_infers_the_wall() -> None:
    from sta_maps import build_from_polygons

    sta = build_from_polygons(DOMAIN, [(100.0, 200.0, shapely.box(300, 200, 400, 400))], R)
    w = CollisionWorld.from_map(sta)
    assert w.radius_m == R and w.wall_margin_m == R
    pts = np.array([[R / 2, 300.0, 150.0], [2 * R, 300.0, 150.0], [350.0, 300.0, 150.0],
                    [300.0 - R / 2, 300.0, 150.0]])
    assert w.points_free(pts).tolist() == [False, True, False, False]
    c = np.column_stack([sta.cell_centroid, np.full(sta.n_cells, 150.0)])
    assert w.points_free(c).all()
    wider = CollisionWorld.from_map(sta, R + 30.0)
    assert wider.wall_margin_m == R + 30.0
    assert not wider.points_free(np.array([[R + 10.0, 300.0, 150.0]]))[0]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_sensed_boxes_match_the_distance_to_the_raw_box(seed: int) -> None:
    rng = np.random.default_rng(seed)
    w = CollisionWorld.from_layers(DOMAIN, [(0.0, 1000.0, shapely.Polygon())], R)
    x0, y0 = rng.uniform([100, 100], [800, 400])
    wx, wy = rng.uniform(10, 150, 2)
    z0, z1 = sorted(rng.uniform(100, 900, 2))
    box = shapely.box(x0, y0, x0 + wx, y0 + wy)
    w.add_box(x0, y0, x0 + wx, y0 + wy, z0, z1)
    p = np.column_stack([rng.uniform(0, 1000, 3000), rng.uniform(0, 600, 3000),
                         rng.uniform(0, 1000, 3000)])
    d = shapely.distance(box, shapely.points(p[:, :2]))
    in_z = (p[:, 2] >= z0 - R) & (p[:, 2] <= z1 + R)
    want = ~(in_z & (d <= R))
    clear = (np.abs(d - R) > 0.01 * R) & (np.abs(p[:, 2] - (z0 - R)) > 1e-6) \
        & (np.abs(p[:, 2] - (z1 + R)) > 1e-6)
    got = w.points_free(p)
    assert np.array_equal(got[clear], want[clear])
    # Safety is one-sided and exact: a point within r of the raw box is never free.
    assert not np.any(got & in_z & (d <= R))
    # … including points exactly r from a corner, where a chord-based buffer would miss.
    ang = np.linspace(np.pi, 1.5 * np.pi, 181)
    ring = np.column_stack([x0 + R * np.cos(ang), y0 + R * np.sin(ang),
                            np.full(ang.size, 0.5 * (z0 + z1))])
    assert not w.points_free(ring).any()


def test_backends_agree_on_a_very_dense_obstacle() -> None:
    """Thousands of edges in one grid cell: the edge grid batches by edge count instead of
    padding every query to the densest cell."""
    # A finely tessellated 30 m disc in a 30 km extent: one grid cell holds all its 2,000
    # edges (a padded table of every cell × 2,000 slots would take half a gigabyte).
    dense = shapely.union_all([shapely.Point(500, 300).buffer(30, quad_segs=500),
                               shapely.box(-30000, -30000, -29000, -29000)])
    rng = np.random.default_rng(5)
    p = np.column_stack([rng.normal(500, 40, 3000), rng.normal(300, 40, 3000)])
    q = p + rng.normal(0, 30, p.shape)
    answers = []
    for name in sorted(BACKENDS):
        backend = BACKENDS[name](dense)
        answers.append((backend.points_blocked(p[:, 0], p[:, 1]),
                        backend.segments_blocked(p[:, 0], p[:, 1], q[:, 0], q[:, 1])))
    for pts, segs in answers[1:]:
        assert np.array_equal(pts, answers[0][0])
        assert np.array_equal(segs, answers[0][1])
    assert 0.2 < answers[0][0].mean() < 0.8
