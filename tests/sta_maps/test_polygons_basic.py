"""The polygon-world path: the academic world, locate against shapely, .sta round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

import sta_maps
from sta_maps.samples import ACADEMIC_DOMAIN_M, academic_obstacles, academic_world


def test_academic_world_has_about_ten_cells_on_one_layer() -> None:
    m = academic_world(radius_m=50.0)
    assert len(m.layers) == 1
    assert 8 <= m.n_cells <= 14
    # Cells avoid the inflated boxes and stay inside the walled domain.
    obst = academic_obstacles().buffer(50.0 - 1e-6)
    polys = m.cell_polygons(0)
    assert not np.any(shapely.intersects(polys, obst.buffer(-1e-3)))
    xmin, _, xmax, _ = ACADEMIC_DOMAIN_M
    assert m.cell_geom[:, 0].min() >= xmin + 50.0 - 1e-9
    assert m.cell_geom[:, 1].max() <= xmax - 50.0 + 1e-9
    # The graph is connected with cycles (alternative routes around boxes).
    assert m.portal_cells.shape[0] >= m.n_cells


def test_locate_agrees_with_shapely_covers() -> None:
    m = academic_world()
    rng = np.random.default_rng(7)
    pts = rng.uniform([-100, -100], [10_100, 6_100], (20_000, 2))
    got = m.locate(pts, 0)
    polys = m.cell_polygons(0)
    cover = shapely.covers(polys[:, None], shapely.points(pts)[None, :])
    in_any = cover.any(axis=0)
    assert np.array_equal(got >= 0, in_any)
    hit = got >= 0
    assert np.all(cover[got[hit], np.flatnonzero(hit)])


def test_sta_round_trip(tmp_path: Path) -> None:
    m = academic_world()
    path = tmp_path / "a.sta"
    sta_maps.save(m, path)
    m2 = sta_maps.load(path)
    for name in ("cell_geom", "portal_cells", "portal_seg", "portal_weight_m", "link_cells"):
        assert np.array_equal(getattr(m, name), getattr(m2, name))
    assert m2.frame == m.frame
    assert shapely.equals(m2.layers[0].obstacles, m.layers[0].obstacles)
