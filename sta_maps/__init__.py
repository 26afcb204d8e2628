"""sta_maps: offline DEM → Synthetic Terrain Avoidance (STA) map (the source's AMWG, A1–A6).

Pure library: deterministic, no network, no global state.
"""
