"""`strata bench dubins` runs, measures both contenders and reports their agreement."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def test_bench_dubins_json_reports_both_and_agreement() -> None:
    pytest.importorskip("ompl.base")
    proc = subprocess.run([sys.executable, "-m", "strata", "bench", "dubins", "--pairs",
                           "20000", "--single", "500", "--ompl-pairs", "5000", "--bridges",
                           "2", "--json"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("ours_path_us", "ours_length_us", "ompl_distance_us",
                "ours_batch_pairs_per_s", "ompl_loop_pairs_per_s", "ratio_batch"):
        assert report[key] > 0, key
    assert report["max_rel_length_diff"] < 1e-6
    assert report["pairs_over_1e-6"] == 0
    assert report["bridge_pairs"] == 2
    for key in ("bridge1_gap_median_r", "bridge2_gap_median_r", "bridge1_ms", "bridge2_ms"):
        assert 0 <= report[key] < float("inf"), key


def test_bench_dubins_rejects_bad_arguments_in_one_line() -> None:
    proc = subprocess.run([sys.executable, "-m", "strata", "bench", "dubins", "--radius",
                           "-3"], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--radius" in proc.stderr
