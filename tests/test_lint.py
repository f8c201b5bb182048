"""ruff (lint and format) and mypy, as configured in pyproject.toml, run with the tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def test_ruff() -> None:
    r = _run("ruff", "check", "controller", "sim", "tests", "bench", "examples", "setup.py")
    assert r.returncode == 0, r.stdout + r.stderr
    r = _run(
        "ruff", "format", "--check", "controller", "sim", "tests", "bench", "examples", "setup.py"
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy() -> None:
    r = _run("mypy")
    assert r.returncode == 0, r.stdout + r.stderr
