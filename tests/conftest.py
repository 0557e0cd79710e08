"""Fixtures shared by several test files."""

from __future__ import annotations

import pytest
from tiny_map import AVAILABLE, MISSING_REASON, World, make_world


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> World:
    """The tiny real map of `tiny_map` (built once per test session)."""
    if not AVAILABLE:
        pytest.skip(MISSING_REASON)
    return make_world(tmp_path_factory.mktemp("tiny-world"))
