"""`strata demo --out DIR`: the main job on the embedded default data (interim: the STA map
of the Jacksboro DEM; a later part turns it into the flight demo)."""

from __future__ import annotations

import argparse

ORDER = 1


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="run the main job on the embedded Jacksboro DEM",
        description="Build the STA map of the embedded Jacksboro fault DEM (5 automatic "
        "layers) and write DIR/jacksboro.sta, DIR/map.png and DIR/map.geojson.")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sta_maps.demo import run_demo
    from sta_maps.report import format_summary

    r = run_demo(args.out)
    print(format_summary(r.sta_map))
    print(f"build {r.build_s:.2f} s, save {r.save_s:.2f} s, GeoJSON {r.export_s:.2f} s, "
          f"plot {r.plot_s:.2f} s")
    for p in (r.map_path, r.geojson_path, r.plot_path):
        print(f"wrote {p}")
    return 0
