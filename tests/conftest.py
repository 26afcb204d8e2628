"""Shared fixtures: where the real DEMs are, and skipping with a reason where they are not."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("STRATA_SHARED_DATA", REPO.parent / "shared" / "data"))
DEMS = {
    "grand_canyon": "dem/grand_canyon_toroweap.tif",
    "st_helens": "dem/mount_st_helens_1980.dem",
    "front_range": "dem/front_range_srtm3.asc",
}
DEM_CRS = {"front_range": "EPSG:4326"}  # the .asc carries no CRS


def shared_dem(name: str) -> Path:
    """Path of a real DEM in ../shared/data/, or skip the test saying why."""
    path = SHARED_DATA / DEMS[name]
    if not path.exists():
        pytest.skip(f"real DEM {path} is absent (shared data not mounted)")
    return path


@pytest.fixture(params=sorted(DEMS))
def real_dem(request: pytest.FixtureRequest) -> tuple[str, Path, str | None]:
    """(name, path, crs override) for each real DEM in ../shared/data/dem/."""
    name = request.param
    return name, shared_dem(name), DEM_CRS.get(name)
