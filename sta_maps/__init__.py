"""sta_maps: offline DEM → Synthetic Terrain Avoidance (STA) map (the source's AMWG, A1–A6).

Pure library: deterministic, no network, no global state.

Public API: `build` (DEM → map), `build_from_polygons` (obstacle geometry → map), `load` /
`save` (the `.sta` file), `StaMap` (with `locate` for point location).
"""

from sta_maps.builder import build_from_polygons
from sta_maps.model import Layer, StaMap

__all__ = ["Layer", "StaMap", "build", "build_from_polygons", "load", "save"]


def __getattr__(name: str):  # type: ignore[no-untyped-def]
    # Lazy: the DEM path pulls in OpenCV/rasterio, the file format only numpy.
    if name == "build":
        from sta_maps.dem import build

        return build
    if name in ("load", "save"):
        from sta_maps import io

        return getattr(io, name)
    raise AttributeError(f"module 'sta_maps' has no attribute {name!r}")
