"""The type stub of the extension and the package's type check: `python -m mypy.stubtest logs._core` compares
python/logs/_core.pyi with the built module (every class, function, attribute and signature; a stale stub
fails here), and `mypy` checks python/logs at the level configured in pyproject.toml ([tool.mypy])."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytest.importorskip("mypy")


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MYPYPATH=str(ROOT / "python"))
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900
    )


def test_core_stub_matches_the_extension():
    run = _run("mypy.stubtest", "logs._core")
    assert run.returncode == 0, run.stdout + run.stderr


def test_package_type_checks():
    run = _run("mypy")  # files and level from pyproject.toml
    assert run.returncode == 0, run.stdout + run.stderr
