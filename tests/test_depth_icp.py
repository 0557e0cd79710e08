"""The ICP of an RGB-D query's depth against the mapping views' depth (`logs.depth_icp`), on real redkitchen
frames: it brings a perturbed query back to its true pose, refuses what it cannot align, and its file is
checked; `logs localize --depth` applies it and records what it did."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logs.datasets import load_dataset
from logs.datasets.images import load_frame_depth
from logs.depth_icp import DepthGrid, DepthIcpConfig, grid_views, refine_with_depth
from logs.errors import MapFormatError
from logs.evaluate import pose_errors
from logs.geometry import exp_se3
from logs.localize import LocalizeConfig, Localizer
from logs.mapdir import DEPTH_GRID, Map

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real test data missing: {DATA}")


@pytest.fixture(scope="module")
def frames():
    return load_dataset(DATA, "7scenes").by_name()


@pytest.fixture(scope="module")
def grid(frames):
    return DepthGrid.from_frames([frames[f"frame-{i:06d}"] for i in (0, 20, 40)])


def _views(grid, frames):
    return grid_views(grid, {n: (frames[n].cam_from_world, frames[n].intrinsics) for n in grid.names})


@pytest.mark.parametrize("query", ["frame-000010", "frame-000030"])
def test_icp_brings_a_query_three_centimetres_off_back_to_its_true_pose(grid, frames, query):
    frame = frames[query]
    start = exp_se3(np.array([0.02, -0.015, 0.015, 0.01, -0.02, 0.015])) @ frame.cam_from_world
    assert pose_errors(start, frame.cam_from_world)[0] > 0.029
    result = refine_with_depth(_views(grid, frames), load_frame_depth(frame), frame.intrinsics, start)
    assert result.applied, result.reason
    t_err, r_err = pose_errors(result.cam_from_world, frame.cam_from_world)
    # The sensor depth and the given poses agree to a few millimetres between frames 10 apart.
    assert t_err < 0.006 and r_err < 0.3, (t_err, r_err)
    assert len(result.views) == 2 and result.correspondences > 1000
    assert result.moved == pytest.approx(pose_errors(start, result.cam_from_world)[0])


def test_icp_keeps_the_pose_and_says_why_when_the_query_sees_nothing_the_views_saw(grid, frames):
    frame = frames["frame-000010"]
    away = exp_se3(np.array([0.0, 0.0, 0.0, 0.0, np.pi, 0.0])) @ frame.cam_from_world  # turned around
    result = refine_with_depth(_views(grid, frames), load_frame_depth(frame), frame.intrinsics, away)
    assert not result.applied and "overlap" in result.reason
    np.testing.assert_array_equal(result.cam_from_world, away)


def test_icp_refuses_a_correction_larger_than_its_limit(grid, frames):
    frame = frames["frame-000010"]
    start = exp_se3(np.array([0.02, -0.015, 0.015, 0.0, 0.0, 0.0])) @ frame.cam_from_world
    strict = DepthIcpConfig(max_translation_fraction=0.001)  # 2 mm at 2 m: the 2.9 cm needed is refused
    result = refine_with_depth(_views(grid, frames), load_frame_depth(frame), frame.intrinsics, start, strict)
    assert not result.applied and "exceeds" in result.reason
    np.testing.assert_array_equal(result.cam_from_world, start)


def test_the_depth_grid_file_round_trips_and_a_damaged_one_is_named(grid, tmp_path):
    path = grid.save(tmp_path)
    loaded = DepthGrid.load(path)
    assert loaded.names == grid.names and loaded.stride == grid.stride
    for a, b in zip(loaded.depth, grid.depth, strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(loaded.normals, grid.normals, strict=True):
        np.testing.assert_allclose(a, b, atol=0.02)  # int8 normals, renormalised
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["depth"] = arrays["depth"][:-1]  # one sample short of the views' shapes
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(MapFormatError, match=f"{DEPTH_GRID}: damaged depth grid"):
        DepthGrid.load(path)


def test_a_grid_view_the_map_does_not_have_is_refused(grid, frames):
    poses = {n: (frames[n].cam_from_world, frames[n].intrinsics) for n in grid.names[1:]}
    with pytest.raises(MapFormatError, match="not a mapping view"):
        grid_views(grid, poses)


def test_localize_with_depth_aligns_the_query_depth_and_records_it(world):
    assert (world.map_dir / DEPTH_GRID).is_file()  # `logs map` with sensor depth writes it
    frame = load_dataset(world.dataset, "7scenes").by_name()["frame-000010"]
    with_icp = Localizer(world.map_dir, LocalizeConfig(use_depth=True)).localize_frame(frame)
    icp = with_icp.refinement["depth_icp"]
    assert icp["applied"], icp["reason"]
    assert icp["views"] and icp["seconds"] > 0
    np.testing.assert_array_equal(with_icp.cam_from_world, with_icp.refinement["cam_from_world"])
    without = Localizer(world.map_dir, LocalizeConfig(use_depth=True, depth_icp=False)).localize_frame(frame)
    assert without.refinement["depth_icp"] == {"applied": False, "reason": "disabled (--no-depth-icp)"}
    # The ICP starts from the photometric pose and moves it by what it records.
    moved = pose_errors(with_icp.cam_from_world, without.cam_from_world)[0]
    assert moved == pytest.approx(icp["moved"], abs=1e-9)
    # Against the dataset's pose of this query the ICP's pose is within a centimetre.
    assert pose_errors(with_icp.cam_from_world, frame.cam_from_world)[0] < 0.01


def test_a_map_without_a_depth_grid_says_so(world, tmp_path):
    copy = world.copy(world.map_dir, "map-without-grid")
    (copy / DEPTH_GRID).unlink()
    assert Map.load(copy).depth_grid() is None
    frame = load_dataset(world.dataset, "7scenes").by_name()["frame-000010"]
    result = Localizer(copy, LocalizeConfig(use_depth=True)).localize_frame(frame)
    assert not result.refinement["depth_icp"]["applied"]
    assert DEPTH_GRID in result.refinement["depth_icp"]["reason"]
