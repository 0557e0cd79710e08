"""Triangulation with known poses on six half-size 7-Scenes redkitchen frames (skipped without the data)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pycolmap
import pytest
from redkitchen_frames import AVAILABLE, MISSING_REASON, half_size_frame

from logs.datasets.base import Frame
from logs.datasets.images import load_frame_depth
from logs.errors import InputError
from logs.features import load_features
from logs.mapdir import FEATURES
from logs.sfm import SfmConfig, load_sparse_model, select_pairs, triangulate

MAP_INDICES = [0, 20, 40, 60, 80, 100]
CONFIG = SfmConfig(progress=False)

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> list[Frame]:
    out = tmp_path_factory.mktemp("images")
    return [half_size_frame(i, out) for i in MAP_INDICES]


@pytest.fixture(scope="module")
def built(frames: list[Frame], tmp_path_factory: pytest.TempPathFactory):
    map_dir = tmp_path_factory.mktemp("map")
    return map_dir, triangulate(frames, map_dir, CONFIG)


def project(frame: Frame, points: np.ndarray) -> np.ndarray:
    cam = points @ frame.cam_from_world[:3, :3].T + frame.cam_from_world[:3, 3]
    k = frame.intrinsics
    return np.stack([k.fx * cam[:, 0] / cam[:, 2] + k.cx, k.fy * cam[:, 1] / cam[:, 2] + k.cy], axis=1)


def test_points_reproject_into_their_images(frames, built):
    map_dir, model = built
    features = load_features(map_dir / FEATURES)
    assert model.num_points > 300
    errors = []
    for t in range(len(model.track_point)):
        frame = frames[model.track_image[t]]
        observed = features[frame.name].keypoints[model.track_keypoint[t]]
        errors.append(np.linalg.norm(project(frame, model.points[model.track_point[t]][None])[0] - observed))
    errors = np.array(errors)
    assert np.median(errors) < 1.0
    assert errors.max() < 4.5  # COLMAP's filter is 4 px


def test_points_are_in_front_of_their_cameras(frames, built):
    _, model = built
    for t in range(len(model.track_point)):
        pose = frames[model.track_image[t]].cam_from_world
        assert (pose[:3, :3] @ model.points[model.track_point[t]] + pose[:3, 3])[2] > 0


def test_two_view_tracks_are_kept(frames, built):
    map_dir, model = built
    lengths = model.track_lengths()
    assert lengths.min() >= 2
    assert np.sum(lengths == 2) > 0.2 * model.num_points
    features = load_features(map_dir / FEATURES)
    dropped = triangulate(
        frames, map_dir.parent / "dropped", replace(CONFIG, keep_two_view_tracks=False), features=features
    )
    assert dropped.num_points < 0.8 * model.num_points


def test_model_on_disk_has_fixed_poses_and_round_trips(frames, built):
    map_dir, model = built
    reconstruction = pycolmap.Reconstruction()
    reconstruction.read_binary(str(map_dir / "sparse"))
    assert reconstruction.num_reg_images() == len(frames)
    for index, frame in enumerate(frames):
        image = reconstruction.images[index + 1]
        assert image.name == frame.name
        pose = np.eye(4)
        pose[:3] = image.cam_from_world().matrix()
        np.testing.assert_allclose(pose, frame.cam_from_world, atol=1e-9)
    # the flat tracks agree with COLMAP's per-image point2D -> point3D links
    features = load_features(map_dir / FEATURES)
    maps = model.point_of_keypoint([len(features[f.name]) for f in frames])
    point_ids = sorted(reconstruction.points3D)
    for index in range(len(frames)):
        image = reconstruction.images[index + 1]
        colmap = [point_ids.index(p.point3D_id) if p.has_point3D() else -1 for p in image.points2D]
        np.testing.assert_array_equal(maps[index], colmap)
    loaded = load_sparse_model(map_dir)
    assert loaded.image_names == model.image_names
    np.testing.assert_allclose(loaded.points, model.points)
    np.testing.assert_array_equal(loaded.colors, model.colors)
    for attr in ("track_point", "track_image", "track_keypoint"):
        np.testing.assert_array_equal(getattr(loaded, attr), getattr(model, attr))


def test_features_file_matches_frames(frames, built):
    map_dir, _ = built
    features = load_features(map_dir / FEATURES)
    assert list(features) == [f.name for f in frames]
    for f in features.values():
        assert f.keypoints.shape[1] == 2 and f.descriptors.dtype == np.uint8
        assert np.all((f.keypoints >= 0) & (f.keypoints <= [320, 240]))


def test_depth_points_back_project_keypoints(frames, built, tmp_path):
    map_dir, model = built
    features = load_features(map_dir / FEATURES)
    with_depth = triangulate(
        frames, tmp_path / "depth", replace(CONFIG, depth_points=True), features=features
    )
    single = np.flatnonzero(with_depth.track_lengths() == 1)
    assert with_depth.stats["num_depth_points"] == len(single) > 1000
    assert with_depth.num_points == model.num_points + len(single)
    sel = np.isin(with_depth.track_point, single)
    for t in np.flatnonzero(sel)[::50]:
        frame = frames[with_depth.track_image[t]]
        point = with_depth.points[with_depth.track_point[t]]
        keypoint = features[frame.name].keypoints[with_depth.track_keypoint[t]]
        np.testing.assert_allclose(project(frame, point[None])[0], keypoint, atol=1e-3)
        z = (frame.cam_from_world[:3, :3] @ point + frame.cam_from_world[:3, 3])[2]
        assert z == pytest.approx(load_frame_depth(frame)[int(keypoint[1]), int(keypoint[0])], abs=1e-4)


def test_pairs_exhaustive_then_by_pose_proximity(frames):
    assert select_pairs(frames, CONFIG) == [(i, j) for i in range(6) for j in range(i + 1, 6)]
    # 80 cameras on a line, all looking along +z: proximity pairs link each camera to its 3 nearest.
    line = [replace(frames[0], name=f"c{i}", cam_from_world=_translated(-float(i))) for i in range(80)]
    pairs = select_pairs(line, replace(CONFIG, num_neighbors=3))
    assert all(j - i <= 3 for i, j in pairs)
    assert (0, 1) in pairs and (78, 79) in pairs and len(pairs) == len(set(pairs))


def _translated(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[0, 3] = x
    return pose


def test_bad_input_raises(frames, tmp_path):
    with pytest.raises(InputError):
        triangulate(frames[:1], tmp_path, CONFIG)
    with pytest.raises(InputError):
        triangulate([frames[0], frames[0]], tmp_path, CONFIG)
    with pytest.raises(InputError):
        triangulate(frames, tmp_path, replace(CONFIG, verification="magic"))


def test_ransac_verification_gives_a_similar_model(frames, built, tmp_path):
    map_dir, model = built
    features = load_features(map_dir / FEATURES)
    ransac = triangulate(frames, tmp_path, replace(CONFIG, verification="ransac"), features=features)
    assert 0.7 * model.num_points < ransac.num_points < 1.3 * model.num_points
    assert np.median(ransac.errors) < 1.0
