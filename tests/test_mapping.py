"""`logs map` pieces and a small end-to-end map of the real redkitchen data."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from logs import _core
from logs.coarse import CoarseLocalizer
from logs.datasets import load_dataset
from logs.datasets.base import Frame, Intrinsics
from logs.errors import InputError
from logs.evaluate import pose_errors
from logs.features import read_grey
from logs.localize import LocalizeConfig, Localizer
from logs.mapdir import MapInfo
from logs.mapping import LoadedView, MapConfig, build_map, grid_depth_points, initial_gaussians, warp_depth
from logs.sfm import SparseModel

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
REDKITCHEN = DATA / "7scenes-redkitchen"


def test_initial_gaussians_follow_3dgs_initialisation():
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (50, 3))
    colors = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    model = SparseModel(["a"], points, colors, np.zeros(50), *(np.zeros(0, np.int64),) * 3)
    g = initial_gaussians(model, sh_degree=2)
    assert len(g) == 50 and g.sh.shape == (50, 9, 3)
    np.testing.assert_allclose(1 / (1 + np.exp(-g.raw_opacities)), 0.1, rtol=1e-5)
    np.testing.assert_allclose(0.28209479177387814 * g.sh[:, 0] + 0.5, colors / 255.0, atol=1e-6)
    np.testing.assert_array_equal(g.sh[:, 1:], 0.0)
    # Scale: sqrt of the mean squared distance to the 3 nearest neighbours, the same on every axis.
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    nearest = np.sort(d, axis=1)[:, 1:4]
    np.testing.assert_allclose(np.exp(g.log_scales[:, 0]), np.sqrt(np.mean(nearest**2, axis=1)), rtol=1e-5)


def test_warp_depth_into_the_same_camera_is_identity_and_moves_with_the_camera():
    intr = Intrinsics(50.0, 50.0, 20.0, 15.0, 40, 30)
    depth = np.full((30, 40), 2.0, np.float32)
    pose = np.eye(4)
    np.testing.assert_allclose(warp_depth(depth, intr, pose, intr, pose), depth, atol=1e-6)
    moved = np.eye(4)
    moved[2, 3] = -0.5  # camera centre at z = +0.5: the camera stepped forward, the wall is 1.5 away
    warped = warp_depth(depth, intr, pose, intr, moved)
    assert np.allclose(warped[warped > 0], 1.5, atol=1e-5) and (warped > 0).mean() > 0.5


def test_grid_depth_points_back_project_the_depth_once_per_voxel():
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0, 40, 30)
    frame = Frame("a", Path("a.png"), intr, np.eye(4))
    color = np.full((30, 40, 3), 0.5, np.float32)
    view = LoadedView(frame, intr, color, np.full((30, 40), 2.0, np.float32), None)
    points, colors = grid_depth_points([view], stride=4)
    assert len(points) == 10 * 7 and colors.dtype == np.uint8 and (colors == 128).all()
    np.testing.assert_allclose(points[:, 2], 2.0)  # on the plane z = 2 in front of the camera
    assert np.abs(points[:, 0]).max() < 1.0 and np.abs(points[:, 1]).max() < 0.8  # inside the view
    twice, _ = grid_depth_points([view, view], stride=4)
    assert len(twice) == len(points), "a second view of the same surface adds no point"
    none = LoadedView(frame, intr, color, None, None)
    assert grid_depth_points([none], stride=4)[0].shape == (0, 3)


def test_map_renders_its_training_views_better_than_its_initialisation(small_map):
    out, info = small_map
    assert info.quality["psnr_mapping"] > info.quality["psnr_mapping_initial"] + 3.0, info.quality
    assert np.isfinite(info.quality["psnr_queries_at_gt"])
    assert info.training["pseudo_views"] > 0, "sensor depth gives the pseudo views a prior"


def test_map_directory_is_complete_and_loadable(small_map):
    out, info = small_map
    for part in ("gaussians.ply", "map.json", "features.npz", "retrieval.npz", "sparse"):
        assert (out / part).exists(), part
    assert not (out / "checkpoint").exists() and not out.with_name(out.name + ".partial").exists()
    loaded = MapInfo.load(out)
    assert [v.name for v in loaded.mapping] == [v.name for v in info.mapping] and len(loaded.mapping) == 6
    g = _core.Gaussians.load(out / "gaussians.ply")
    assert len(g) == info.stats["num_gaussians"]


def test_map_records_where_it_renders_each_mapping_view_best(small_map, tmp_path):
    out, info = small_map
    loaded = MapInfo.load(out)
    for view in loaded.mapping:
        shift, _ = pose_errors(np.asarray(view.map_cam_from_world), view.pose())
        assert shift < 0.1, (view.name, shift)  # refined from the given pose: nearby (or kept)
    assert 0 < info.quality["map_pose_offset_median"] < 0.1 and info.quality["map_pose_offset_median_deg"] < 5
    frame = load_dataset(REDKITCHEN, "7scenes").by_name()[info.query_names[0]]
    coarse = CoarseLocalizer.load(out).localize(read_grey(frame.image_path), frame.intrinsics)
    assert coarse.ok, coarse.reason
    refined = Localizer(out).refine(frame, coarse)
    alignment = refined["alignment"]
    assert alignment["applied"] and len(alignment["anchors"]) == 3
    assert pose_errors(refined["cam_from_world"], refined["map_frame_cam_from_world"])[0] < 0.1
    unaligned = Localizer(out, LocalizeConfig(align=False)).refine(frame, coarse)
    np.testing.assert_array_equal(unaligned["cam_from_world"], refined["map_frame_cam_from_world"])
    # Refinement that is rejected keeps the PnP pose, which is in the given frame: it is not moved.
    facing_away = dataclasses.replace(
        coarse, cam_from_world=np.diag([-1.0, 1.0, -1.0, 1.0]) @ coarse.cam_from_world
    )
    rejected = Localizer(out).refine(frame, facing_away)
    assert not rejected["accepted"] and not rejected["alignment"]["applied"], rejected["alignment"]
    np.testing.assert_array_equal(rejected["cam_from_world"], facing_away.cam_from_world)
    # A map written before map-optimal poses were recorded still localizes, unaligned, and says why.
    old = tmp_path / "old-map"
    shutil.copytree(out, old)
    data = json.loads((old / "map.json").read_text())
    for view in data["mapping"]:
        del view["map_cam_from_world"]
    (old / "map.json").write_text(json.dumps(data))
    from_old = Localizer(old).refine(frame, coarse)
    assert not from_old["alignment"]["applied"] and "rebuild" in from_old["alignment"]["reason"]
    np.testing.assert_allclose(from_old["cam_from_world"], refined["map_frame_cam_from_world"], atol=1e-12)
    # A damaged map-optimal pose is named, not used.
    data["mapping"] = json.loads((out / "map.json").read_text())["mapping"]
    data["mapping"][1]["map_cam_from_world"][3] = [0, 0, 1, 1]
    (old / "map.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=f"map_cam_from_world of {data['mapping'][1]['name']}"):
        Localizer(old)


def test_resume_continues_from_the_checkpoint(tmp_path, monkeypatch):
    if not REDKITCHEN.is_dir():
        pytest.skip(f"real test data missing: {REDKITCHEN}")
    import logs.mapping as mapping

    out = tmp_path / "m"
    config = MapConfig(iterations=120, downscale=8, pseudo_views_per_pair=0, checkpoint_every=50)
    real_train, real_save = mapping.train, mapping.save_checkpoint

    def interrupted(gaussians, views, cfg, workdir, start=0, fingerprint=None, exposures=None):
        # Train towards 120 iterations, die like a killed process after the checkpoint at 50.
        def stop_after_checkpoint(*args):
            real_save(*args)
            raise KeyboardInterrupt

        monkeypatch.setattr(mapping, "save_checkpoint", stop_after_checkpoint)
        real_train(gaussians, views, cfg, workdir, start, fingerprint, exposures)

    monkeypatch.setattr(mapping, "train", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_map(REDKITCHEN, "7scenes", out, config, split={"train_count": 3}, dataset_options={})
    assert not out.exists(), "an interrupted run must not leave a finished-looking map"
    assert (tmp_path / "m.partial" / "checkpoint" / "state.json").is_file()
    monkeypatch.setattr(mapping, "train", real_train)
    monkeypatch.setattr(mapping, "save_checkpoint", real_save)
    info = build_map(
        REDKITCHEN, "7scenes", out, config, split={"train_count": 3}, dataset_options={}, resume=True
    )
    assert info.training["iterations"] == 120
    assert info.quality["psnr_mapping_initial"] is None, (
        "a resumed run starts from the checkpoint, not the SfM init"
    )


def test_depth_priors_are_read_from_a_folder_and_resized(tmp_path):
    if not REDKITCHEN.is_dir():
        pytest.skip(f"real test data missing: {REDKITCHEN}")
    from logs.datasets import load_dataset
    from logs.errors import InputError
    from logs.mapping import load_views

    frames = load_dataset(REDKITCHEN, "7scenes").frames[:2]
    priors = tmp_path / "priors"
    priors.mkdir()
    np.save(priors / f"{frames[0].name}.npy", np.full((48, 64), 3.0, np.float32))
    np.save(priors / f"{frames[1].name}.npy", np.zeros((4, 4, 4), np.float32))
    views = load_views(frames[:1], MapConfig(depth=str(priors), downscale=8))
    assert views[0].prior.shape == (60, 80) and np.allclose(views[0].prior, 3.0)
    assert views[0].depth is None, "with a prior folder the sensor depth is not used"
    with pytest.raises(InputError, match="2-D"):
        load_views(frames[1:2], MapConfig(depth=str(priors), downscale=8))
    with pytest.raises(FileNotFoundError, match="no depth prior"):
        load_views(load_dataset(REDKITCHEN, "7scenes").frames[2:3], MapConfig(depth=str(priors), downscale=8))


def test_map_cli_rejects_a_negative_depth_weight_before_any_work(tmp_path, capsys):
    from logs.cli import main

    out = tmp_path / "map"
    argv = ["map", str(REDKITCHEN), "--format", "7scenes", "--out", str(out), "--lambda-depth", "-1"]
    assert main(argv) == 2
    assert "argument --lambda-depth: must be a finite number >= 0, got '-1'" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "map.partial").exists()


def test_the_depth_weight_pulls_the_map_onto_the_sensor_depth(small_map, tmp_path):
    """The same map trained without the sensor-depth L1 renders depth further from the sensor's."""
    out, info = small_map
    config = MapConfig(iterations=250, downscale=8, pseudo_views_per_pair=2, lambda_depth=0.0)
    no_depth = build_map(
        REDKITCHEN, "7scenes", tmp_path / "m", config, split={"train_count": 6}, dataset_options={}
    )
    assert (
        no_depth.training["options"]["lambda_depth"] == 0.0
        and info.training["options"]["lambda_depth"] == 0.5
    )

    def depth_error(map_dir) -> float:
        from logs.datasets.images import load_frame
        from logs.geometry import camera_of
        from logs.mapdir import Map

        m = Map.load(map_dir)
        by_name = load_dataset(REDKITCHEN, "7scenes").by_name()
        errors = []
        for view in m.info.mapping:
            _, depth, intr = load_frame(by_name[view.name], 8)
            r = _core.render(m.gaussians, camera_of(intr), view.pose())
            ok = (depth > 0) & (r.occupancy > 0.5)
            errors.append(np.abs(r.depth[ok] / r.occupancy[ok] - depth[ok]))
        return float(np.median(np.concatenate(errors)))

    assert depth_error(out) < 0.8 * depth_error(tmp_path / "m")


def test_a_map_without_sensor_depth_gets_a_multi_view_stereo_prior(tmp_path):
    """--depth mvs: the mapping views get metric depth where the sweep is confident (the L1 loss) and a prior
    everywhere it found depth (Pearson), and the pseudo views run on it."""
    if not REDKITCHEN.is_dir():
        pytest.skip(f"real test data missing: {REDKITCHEN}")
    config = MapConfig(iterations=40, downscale=8, depth="mvs", pseudo_views_per_pair=2, mvs_confidence=0.0)
    info = build_map(
        REDKITCHEN, "7scenes", tmp_path / "m", config, split={"train_count": 6}, dataset_options={}
    )
    prior = info.training["depth_prior"]
    assert prior["source"] == "mvs" and 0.0 < prior["metric_fraction_mean"] < 1.0, prior
    assert info.training["pseudo_views"] > 0 and info.timings["depth_prior"] > 0


def test_sh_degree_defaults_to_1_with_sensor_depth_and_3_without():
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0, 40, 30)
    frame = Frame("a", Path("a.png"), intr, np.eye(4))
    color = np.full((30, 40, 3), 0.5, np.float32)
    with_depth = LoadedView(frame, intr, color, np.full((30, 40), 2.0, np.float32), None)
    rgb = LoadedView(frame, intr, color, None, None)
    assert MapConfig(depth="sensor").resolved_sh_degree([rgb, with_depth]) == 1
    # A "sensor" dataset without depth images is RGB data; metric depth from geometry is not sensor depth.
    assert MapConfig(depth="sensor").resolved_sh_degree([rgb, rgb]) == 3
    for depth in ("none", "mvs", "sparse"):
        assert MapConfig(depth=depth).resolved_sh_degree([with_depth]) == 3
    assert MapConfig(depth="sensor", sh_degree=3).resolved_sh_degree([with_depth]) == 3
    with pytest.raises(InputError, match="sh_degree"):
        MapConfig(sh_degree=4).check()
