"""`strata experiment` and `strata bench planner` from the command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def _strata(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "strata", *args], capture_output=True,
                          text=True, timeout=300, check=False)


def test_fig34_writes_a_plot_and_a_table(tmp_path: Path) -> None:
    proc = _strata("experiment", "fig34", "--seed", "1", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "fig34.png").stat().st_size > 10_000
    table = (tmp_path / "fig34.md").read_text()
    assert "time-bounded" in table and "free" in table
    assert "collisions=" in proc.stdout


def test_fig47_shows_the_budget_and_the_reroute(tmp_path: Path) -> None:
    proc = _strata("experiment", "fig47", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "fig47.md").read_text()
    assert "SDR budget" in text and "of 2000 samples" in text
    assert "reroute" in text and "sdr_failed" in text


def test_bad_arguments_are_one_line_errors(tmp_path: Path) -> None:
    proc = _strata("experiment", "fig41", "--runs", "0", "--out", str(tmp_path))
    assert proc.returncode != 0
    assert proc.stderr.strip().count("\n") == 0 and "--runs" in proc.stderr
    proc = _strata("experiment", "canyon", "--dem", str(tmp_path / "nope.tif"),
                   "--out", str(tmp_path))
    assert proc.returncode != 0 and "nope.tif" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_fig41_counts_failures_per_policy(tmp_path: Path) -> None:
    proc = _strata("experiment", "fig41", "--runs", "2", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "fig41.md").read_text()
    for label in ("no obstacle", "keep goal", "skip waypoint"):
        assert label in text
    assert (tmp_path / "fig41.png").exists()
