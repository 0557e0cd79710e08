"""The ICP of an RGB-D query's depth against the mapping views' depth (`logs.depth_icp`), on real redkitchen
frames: it brings a perturbed query back to its true pose, refuses what it cannot align, is the plain numpy
loop below (the core runs it), and its file is checked; `logs localize --depth` applies it and records what it
did."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logs.datasets import load_dataset
from logs.datasets.images import load_frame_depth
from logs.depth_icp import (
    CONVERGED_STEP,
    DepthGrid,
    DepthIcpConfig,
    GridView,
    align_points,
    checked_views,
    grid_views,
    query_points,
    refine_with_depth,
)
from logs.errors import MapFormatError
from logs.evaluate import pose_errors
from logs.geometry import exp_se3, exp_so3, invert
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


def _poses(grid, frames):
    """The grid views' given poses and intrinsics, as map.json would give them."""
    return {n: (frames[n].cam_from_world, frames[n].intrinsics) for n in grid.names}


def _views(grid, frames):
    return grid_views(grid, _poses(grid, frames))


def _associate(view: GridView, world: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projective correspondences of world points in one view (logs_core::icp's contract, read plainly): the
    indices into ``world``, the view's surface points and unit normals in the world, within ``gate``."""
    r, t = view.cam_from_world[:3, :3], view.cam_from_world[:3, 3]
    cam = world @ r.T + t
    z = cam[:, 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    k, stride = view.intrinsics, view.stride
    u = k.fx * cam[:, 0] / zs + k.cx - 0.5
    v = k.fy * cam[:, 1] / zs + k.cy - 0.5
    h, w = view.depth.shape
    j = np.rint((u - stride // 2) / stride)
    i = np.rint((v - stride // 2) / stride)
    inside = front & (j >= 0) & (j < w) & (i >= 0) & (i < h)
    idx = np.flatnonzero(inside)
    ii, jj = i[idx].astype(np.intp), j[idx].astype(np.intp)
    zq = view.depth[ii, jj].astype(np.float64)
    has = zq > 0
    idx, ii, jj, zq = idx[has], ii[has], jj[has], zq[has]
    px, py = jj * stride + stride // 2 + 0.5, ii * stride + stride // 2 + 0.5
    q_cam = np.stack([(px - k.cx) / k.fx * zq, (py - k.cy) / k.fy * zq, zq], axis=1)
    near = np.linalg.norm(cam[idx] - q_cam, axis=1) < gate
    idx, q_cam = idx[near], q_cam[near]
    n_cam = view.normals[ii[near], jj[near]].astype(np.float64)
    return idx, (q_cam - t) @ r, n_cam @ r


def icp_plain(
    views: list[GridView], cam_points: np.ndarray, start: np.ndarray, config: DepthIcpConfig
) -> dict:
    """The ICP loop of logs_core::icp in numpy, step by step as its contract says."""
    depth_scale = float(np.median(cam_points[:, 2]))
    world_from_cam = invert(start)
    world = cam_points @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
    counts = [len(_associate(v, world, config.gates[0])[0]) for v in views]
    order = sorted(range(len(views)), key=lambda i: (-counts[i], i))[: config.views]
    chosen = [i for i in order if counts[i] > 0]
    if sum(counts[i] for i in order) < config.min_correspondences:
        return {"status": "too_little_overlap", "views": chosen}
    iterations, rms, used = 0, 0.0, 0
    for gate in config.gates:
        for _ in range(config.iterations_per_gate):
            world = cam_points @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
            found = [_associate(views[i], world, gate) for i in chosen]
            idx = np.concatenate([f[0] for f in found])
            if len(idx) < config.min_correspondences:
                return {"status": "too_few_correspondences", "views": chosen, "iterations": iterations}
            p, q, n = world[idx], np.concatenate([f[1] for f in found]), np.concatenate([f[2] for f in found])
            residual = np.einsum("ij,ij->i", p - q, n)
            sigma = max(1.4826 * float(np.median(np.abs(residual))), 1e-6 * gate)
            weight = 1.0 / np.maximum(1.0, np.abs(residual) / (config.huber * sigma))
            jac = np.hstack([np.cross(p, n), n])
            hess = (jac * weight[:, None]).T @ jac
            hess += 1e-9 * np.trace(hess) * np.eye(6)
            step = np.linalg.solve(hess, -(jac * weight[:, None]).T @ residual)
            update = np.eye(4)
            update[:3, :3], update[:3, 3] = exp_so3(step[:3]), step[3:]
            world_from_cam = update @ world_from_cam
            iterations += 1
            used, rms = len(idx), float(np.sqrt(np.sum(weight * residual**2) / np.sum(weight)))
            if (
                np.linalg.norm(step[3:]) < CONVERGED_STEP * depth_scale
                and np.linalg.norm(step[:3]) < CONVERGED_STEP
            ):
                break
    return {
        "status": "aligned",
        "views": chosen,
        "cam_from_world": invert(world_from_cam),
        "iterations": iterations,
        "correspondences": used,
        "rms_residual": rms,
    }


@pytest.mark.parametrize(
    ("query", "offset"),
    [
        ("frame-000010", [0.02, -0.015, 0.015, 0.01, -0.02, 0.015]),
        ("frame-000030", [-0.01, 0.02, -0.03, -0.02, 0.01, 0.0]),
        ("frame-000050", [0.04, 0.0, 0.02, 0.0, 0.03, -0.02]),
    ],
)
def test_the_cores_icp_is_the_plain_numpy_loop(grid, frames, query, offset):
    frame = frames[query]
    start = exp_se3(np.array(offset)) @ frame.cam_from_world
    config = DepthIcpConfig()
    cam_points = query_points(load_frame_depth(frame), frame.intrinsics, config.query_stride)
    plain = icp_plain(checked_views(grid, _poses(grid, frames)), cam_points, start, config)
    core = align_points(_views(grid, frames), cam_points, start, config)
    assert (core.status, core.views) == (plain["status"], plain["views"]) == ("aligned", plain["views"])
    assert (core.iterations, core.correspondences) == (plain["iterations"], plain["correspondences"])
    assert core.iterations > 3 and core.correspondences > 1000
    # The same sums in another order: f64 rounding apart.
    np.testing.assert_allclose(core.cam_from_world, plain["cam_from_world"], atol=1e-9)
    assert core.rms_residual == pytest.approx(plain["rms_residual"], rel=1e-9)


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
