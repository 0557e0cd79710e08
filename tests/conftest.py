"""Fixtures shared by several test files."""

from __future__ import annotations

from pathlib import Path

import pytest
from tiny_map import AVAILABLE, MISSING_REASON, World, make_world


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> World:
    """The tiny real map of `tiny_map` (built once per test session)."""
    if not AVAILABLE:
        pytest.skip(MISSING_REASON)
    return make_world(tmp_path_factory.mktemp("tiny-world"))


REDKITCHEN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


@pytest.fixture(scope="session")
def small_map(tmp_path_factory):
    """A few-shot redkitchen map: 6 views over the whole sequence, 250 iterations at 1/8 size."""
    from logs.mapping import MapConfig, build_map

    if not REDKITCHEN.is_dir():
        pytest.skip(f"real test data missing: {REDKITCHEN}")
    out = tmp_path_factory.mktemp("maps") / "redkitchen"
    # SH degree 3 (the default with sensor depth is 1): the wrong-start and confidence cases below were set on
    # this map; with degree 1 one query of this 6-view, 1/8-size map ends 5.6° off at confidence 0.500, on the
    # threshold (docs/benchmarks.md measures the confidence on real maps of both degrees).
    config = MapConfig(
        iterations=250, downscale=8, pseudo_views_per_pair=2, checkpoint_every=100, sh_degree=3
    )
    info = build_map(REDKITCHEN, "7scenes", out, config, split={"train_count": 6}, dataset_options={})
    return out, info
