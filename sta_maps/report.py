"""Human and machine summaries of an STA map (what `strata map info` shows): layers, cells,
portals, links, areas, thin cells, corridors lost by simplification, build time per stage."""

from __future__ import annotations

from typing import Any

import numpy as np

from sta_maps.model import StaMap

STAGE_ORDER = ("read_project", "threshold_contour", "simplify_inflate", "corridors_report",
               "decompose", "graph", "preview", "write")


def summary(m: StaMap) -> dict[str, Any]:
    """A JSON-ready summary of the map."""
    layer_stats = {int(d.get("index", i)): d for i, d in enumerate(m.stats.get("layers", []))}
    layers = []
    pl = m.cell_layer[m.portal_cells[:, 0]] if m.portal_cells.size else np.zeros(0, int)
    for ly in m.layers:
        sl = m.layer_cells(ly.index)
        area = m.cell_area_m2[sl]
        width = m.cell_geom[sl, 1] - m.cell_geom[sl, 0]
        st = layer_stats.get(ly.index, {})
        thin_w = float(m.stats.get("thin_width_m", 2.0 * float(m.params.get("radius_m", 0))))
        layers.append({
            "index": ly.index, "z_lo_m": ly.z_lo_m, "z_hi_m": ly.z_hi_m,
            "cells": int(sl.stop - sl.start), "portals": int(np.count_nonzero(pl == ly.index)),
            "free_area_m2": ly.free_area_m2, "cell_area_total_m2": float(area.sum()),
            "cell_area_min_m2": float(area.min()) if area.size else 0.0,
            "cell_area_median_m2": float(np.median(area)) if area.size else 0.0,
            "cell_area_max_m2": float(area.max()) if area.size else 0.0,
            "thin_cells": int(np.count_nonzero(width < thin_w)),
            "corridors_lost": st.get("corridors_lost"),
        })
    return {
        "cells": m.n_cells, "portals": int(m.portal_cells.shape[0]),
        "links": int(m.link_cells.shape[0]), "layers": layers,
        "domain_m": list(m.domain), "frame": m.frame.to_dict(), "params": m.params,
        "provenance": m.provenance, "thin_width_m": m.stats.get("thin_width_m"),
        "stages_s": m.stats.get("stages_s", {}),
    }


def format_summary(m: StaMap) -> str:
    """Multi-line text summary of the map."""
    s = summary(m)
    prov = s["provenance"]
    lines = [
        f"source: {prov.get('dem_name', prov.get('source', '?'))}"
        + (f" (sha256 {prov['dem_sha256'][:12]}…, CRS {prov.get('dem_crs')})"
           if "dem_sha256" in prov else ""),
        f"frame: {m.frame.crs} origin {m.frame.origin_lat_deg:.6f}°, "
        f"{m.frame.origin_lon_deg:.6f}°; domain {m.domain[2] - m.domain[0]:.0f} x "
        f"{m.domain[3] - m.domain[1]:.0f} m",
        f"totals: {s['cells']} cells, {s['portals']} portals, {s['links']} inter-layer links;"
        f" radius {m.params.get('radius_m')} m, clearance {m.params.get('clearance_m', '-')} m,"
        f" tolerance {m.params.get('tolerance_m', '-')} m; thin = width < "
        f"{s['thin_width_m']} m",
        "layer  z_lo..z_hi (m)      cells portals  free km²  median cell m²  thin  "
        "corridors lost (regions/closed, area m²)",
    ]
    for ly in s["layers"]:
        cl = ly["corridors_lost"]
        cl_txt = (f"{cl['regions_lost']}/{cl['corridors_closed']}, "
                  f"{cl['regions_lost_area_m2']:.0f}" if cl else "-")
        lines.append(
            f"{ly['index']:5d}  {ly['z_lo_m']:8.1f}..{ly['z_hi_m']:<8.1f}  {ly['cells']:6d}"
            f" {ly['portals']:7d}  {ly['free_area_m2'] / 1e6:8.2f}  "
            f"{ly['cell_area_median_m2']:14.0f}  {ly['thin_cells']:4d}  {cl_txt}")
    st = s["stages_s"]
    if st:
        parts = [f"{k} {st[k]:.3f}" for k in STAGE_ORDER if k in st]
        parts += [f"{k} {v:.3f}" for k, v in st.items() if k not in STAGE_ORDER]
        lines.append("build stages (s): " + ", ".join(parts))
    return "\n".join(lines)
