"""`strata bench`: the group that holds every benchmark (`strata bench map`, ...)."""

from __future__ import annotations

import argparse

ORDER = 0  # registered before the modules that add benchmarks to it


def register(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    parser = subparsers.add_parser(
        "bench",
        help="run a benchmark (measures; never asserts timings)",
        description="Benchmarks: each measures its target and its anchors in one run.",
    )
    bench_sub = parser.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    bench_sub.required = True
    return bench_sub
