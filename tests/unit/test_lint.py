"""The lint gate: `make lint` (ruff, configured in pyproject.toml) reports nothing."""
from __future__ import annotations

import subprocess
import sys

import pytest

from helpers import REPO

# The Makefile's lint target runs exactly this command (checked below, so the two cannot drift).
LINT = ["ruff", "check", "--no-cache", "src", "tests", "benchmarks", "scripts"]


def test_make_lint_runs_the_same_command():
    assert " ".join(LINT) in (REPO / "Makefile").read_text()


def test_ruff_reports_nothing():
    # ruff is pinned in requirements.txt; run the venv's copy (python -m ruff), not whatever is on PATH.
    proc = subprocess.run([sys.executable, "-m", *LINT], cwd=REPO, capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        pytest.fail(f"`make lint` (ruff) reports (exit {proc.returncode}):\n{proc.stdout}{proc.stderr}",
                    pytrace=False)
