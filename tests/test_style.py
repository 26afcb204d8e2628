"""The tree is ruff-clean (the README's test command checks style too)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO


def test_ruff_clean() -> None:
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    proc = subprocess.run([ruff, "check", "--quiet", str(REPO)], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_cli_help_on_every_level() -> None:
    from strata.cli import build_parser

    parser = build_parser()
    stack = [([], parser)]
    seen = 0
    while stack:
        prefix, p = stack.pop()
        proc = subprocess.run([sys.executable, "-m", "strata", *prefix, "--help"],
                              capture_output=True, text=True, timeout=60, check=False)
        assert proc.returncode == 0, (prefix, proc.stderr)
        seen += 1
        for action in p._actions:
            choices = getattr(action, "choices", None)
            if isinstance(choices, dict):
                stack.extend(([*prefix, name], sub) for name, sub in choices.items())
    assert seen >= 2
