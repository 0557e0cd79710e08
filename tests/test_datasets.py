"""Dataset readers on tiny fake datasets written to tmp_path.

Each format gets a round trip: build known cam_from_world poses, write them in the dataset's own convention,
read them back through the reader and compare. Plus intrinsics, splits, undistortion and error messages.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from logs.datasets import FORMATS, Intrinsics, load_dataset, read_points3d_xyz
from logs.datasets.images import load_rgb
from logs.errors import DatasetError, InputError

W, H = 8, 6


def random_poses(n: int, seed: int = 0) -> list[np.ndarray]:
    """n random cam_from_world 4x4 poses."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(n):
        rot = pycolmap.Rotation3d(rng.normal(size=3)).matrix()
        t = np.eye(4)
        t[:3, :3] = rot
        t[:3, 3] = rng.normal(size=3) * 2.0
        poses.append(t)
    return poses


def write_image(path: Path, width: int = W, height: int = H, seed: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.random.default_rng(seed).integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), img)


def inv(t: np.ndarray) -> np.ndarray:
    return np.linalg.inv(t)


def quat_wxyz(rot: np.ndarray) -> np.ndarray:
    x, y, z, w = pycolmap.Rotation3d(rot).quat  # pycolmap is xyzw
    return np.array([w, x, y, z])


def assert_pose_close(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> None:
    assert a.shape == (4, 4) and a.dtype == np.float64
    np.testing.assert_allclose(a, b, atol=atol)


# ---------------------------------------------------------------- 7-Scenes


def write_sevenscenes_frame(
    folder: Path, index: int, cam_from_world: np.ndarray, ext: str, noise: float
) -> None:
    stem = folder / f"frame-{index:06d}"
    write_image(stem.with_name(stem.name + f".color.{ext}"), seed=index)
    depth = np.full((H, W), 1500, dtype=np.uint16)
    depth[0, 0], depth[0, 1] = 0, 65535
    cv2.imwrite(str(stem.with_name(stem.name + ".depth.png")), depth)
    c2w = inv(cam_from_world)
    c2w[:3, :3] += noise * np.random.default_rng(index).normal(size=(3, 3))  # 7-Scenes is slightly off
    np.savetxt(stem.with_name(stem.name + ".pose.txt"), c2w)


def test_sevenscenes_flat_round_trip(tmp_path: Path) -> None:
    poses = random_poses(6)
    for i, pose in enumerate(poses):
        write_sevenscenes_frame(tmp_path, 10 * i, pose, "jpg", noise=0.0)
    ds = load_dataset(tmp_path, "7scenes")
    assert [f.name for f in ds.frames] == [f"frame-{10 * i:06d}" for i in range(6)]
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
        assert frame.depth_scale == 1000.0 and frame.depth_path is not None
    assert ds.frames[0].intrinsics == Intrinsics(525.0, 525.0, 320.0, 240.0, W, H)
    # Suggested split of the flat layout: frame numbers multiple of 20 map, the others are queries.
    assert ds.train_names == ["frame-000000", "frame-000020", "frame-000040"]
    assert ds.test_names == ["frame-000010", "frame-000030", "frame-000050"]
    assert load_dataset(tmp_path, "7scenes", flat_split_every=None).train_names is None
    custom = load_dataset(tmp_path, "7scenes", intrinsics=(500.0, 501.0, 4.0, 3.0))
    assert custom.frames[0].intrinsics == Intrinsics(500.0, 501.0, 4.0, 3.0, W, H)


def test_sevenscenes_orthonormalises_rotation(tmp_path: Path) -> None:
    poses = random_poses(3, seed=1)
    for i, pose in enumerate(poses):
        write_sevenscenes_frame(tmp_path, i, pose, "png", noise=3e-4)
    ds = load_dataset(tmp_path, "7scenes")
    for frame, pose in zip(ds.frames, poses, strict=True):
        r = frame.cam_from_world[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        assert_pose_close(frame.cam_from_world, pose, atol=5e-3)


def test_sevenscenes_official_layout_and_split(tmp_path: Path) -> None:
    poses = random_poses(4, seed=2)
    for s, seq in enumerate(("seq-01", "seq-02")):
        for i in range(2):
            write_sevenscenes_frame(tmp_path / seq, i, poses[2 * s + i], "png", noise=0.0)
    (tmp_path / "TrainSplit.txt").write_text("sequence1\n")
    (tmp_path / "TestSplit.txt").write_text("sequence2\n\n")
    ds = load_dataset(tmp_path, "7scenes")
    names = ["seq-01/frame-000000", "seq-01/frame-000001", "seq-02/frame-000000", "seq-02/frame-000001"]
    assert [f.name for f in ds.frames] == names
    assert ds.train_names == names[:2] and ds.test_names == names[2:]
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
    (tmp_path / "TestSplit.txt").write_text("sequence2\nseq three\n")
    with pytest.raises(DatasetError, match=r"TestSplit.txt:2"):
        load_dataset(tmp_path, "7scenes")


def test_sevenscenes_depth_camera_intrinsics(tmp_path: Path) -> None:
    write_sevenscenes_frame(tmp_path, 0, random_poses(1)[0], "png", noise=0.0)
    nominal = load_dataset(tmp_path, "7scenes")  # no camera-intrinsics.txt: the nominal depth camera
    assert nominal.frames[0].depth_intrinsics == Intrinsics(585.0, 585.0, 320.0, 240.0, W, H)
    np.savetxt(tmp_path / "camera-intrinsics.txt", [[580.0, 0, 319.0], [0, 581.0, 241.0], [0, 0, 1]])
    ds = load_dataset(tmp_path, "7scenes")
    assert ds.frames[0].depth_intrinsics == Intrinsics(580.0, 581.0, 319.0, 241.0, W, H)
    assert ds.extra["depth_intrinsics"] == [580.0, 581.0, 319.0, 241.0]
    given = load_dataset(tmp_path, "7scenes", depth_intrinsics=(525.0, 525.0, 320.0, 240.0))
    assert given.frames[0].depth_intrinsics == given.frames[0].intrinsics  # registered already
    (tmp_path / "camera-intrinsics.txt").write_text("585 0 320\n0 585\n")
    with pytest.raises(DatasetError, match=r"camera-intrinsics.txt.*3x3"):
        load_dataset(tmp_path, "7scenes")


def test_sevenscenes_bad_pose_file(tmp_path: Path) -> None:
    write_sevenscenes_frame(tmp_path, 0, random_poses(1)[0], "png", noise=0.0)
    (tmp_path / "frame-000000.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DatasetError, match=r"frame-000000.pose.txt.*16 numbers"):
        load_dataset(tmp_path, "7scenes")


# ---------------------------------------------------------------- Cambridge


def write_cambridge(root: Path, poses: list[np.ndarray], n_train: int) -> list[str]:
    files = [f"seq{1 + i // 3}/frame{i:05d}.png" for i in range(len(poses))]
    for f in files:
        write_image(root / f)
    header = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
    for split, chunk in (("train", slice(0, n_train)), ("test", slice(n_train, None))):
        lines = []
        for f, pose in zip(files[chunk], poses[chunk], strict=True):
            center = -pose[:3, :3].T @ pose[:3, 3]
            lines.append(" ".join([f, *(repr(float(v)) for v in [*center, *quat_wxyz(pose[:3, :3])])]))
        (root / f"dataset_{split}.txt").write_text(header + "\n".join(lines) + "\n")
    return files


def write_colmap_model(
    folder: Path,
    names: list[str],
    poses: list[np.ndarray],
    model: str,
    params: list[float],
    size: tuple[int, int],
) -> None:
    recon = pycolmap.Reconstruction()
    camera = pycolmap.Camera.create_from_model_name(1, model, 1.0, size[0], size[1])
    camera.params = params
    recon.add_camera_with_trivial_rig(camera)
    for i, (name, pose) in enumerate(zip(names, poses, strict=True), start=1):
        image = pycolmap.Image(name=name, camera_id=1, image_id=i)
        recon.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pose[:3, :4]))
    folder.mkdir(parents=True, exist_ok=True)
    recon.write_binary(str(folder))


def test_cambridge_round_trip_with_intrinsics(tmp_path: Path) -> None:
    poses = random_poses(5, seed=3)
    write_cambridge(tmp_path, poses, n_train=3)
    ds = load_dataset(tmp_path, "cambridge", intrinsics=(10.0, 10.0, 4.0, 3.0))
    assert [f.name for f in ds.frames] == [f"seq{1 + i // 3}/frame{i:05d}" for i in range(5)]
    assert ds.train_names == [f.name for f in ds.frames[:3]] and ds.test_names == [
        f.name for f in ds.frames[3:]
    ]
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
    assert ds.frames[0].intrinsics == Intrinsics(10.0, 10.0, 4.0, 3.0, W, H)


def test_cambridge_needs_intrinsics(tmp_path: Path) -> None:
    write_cambridge(tmp_path, random_poses(2), n_train=1)
    with pytest.raises(DatasetError, match="intrinsics"):
        load_dataset(tmp_path, "cambridge")


def test_cambridge_intrinsics_from_colmap_model(tmp_path: Path) -> None:
    poses = random_poses(4, seed=4)
    files = write_cambridge(tmp_path, poses, n_train=2)
    # Model at twice the image resolution: intrinsics are scaled to the images on disk.
    write_colmap_model(
        tmp_path / "sparse" / "0", files, poses, "SIMPLE_RADIAL", [20.0, 8.0, 6.0, 0.0], (16, 12)
    )
    ds = load_dataset(tmp_path, "cambridge")
    assert ds.frames[0].intrinsics == Intrinsics(10.0, 10.0, 4.0, 3.0, W, H)
    assert ds.frames[0].image_path == tmp_path / files[0]  # no distortion: no undistorted copy


def test_cambridge_malformed_line(tmp_path: Path) -> None:
    write_cambridge(tmp_path, random_poses(3), n_train=2)
    path = tmp_path / "dataset_train.txt"
    path.write_text(path.read_text() + "seq9/frame00009.png 1 2 3\n")
    with pytest.raises(DatasetError, match=r"dataset_train.txt:6: expected"):
        load_dataset(tmp_path, "cambridge", intrinsics=(10.0, 10.0, 4.0, 3.0))


# ---------------------------------------------------------------- LLFF


def write_llff(root: Path, poses: list[np.ndarray], factor: int = 8, focal: float = 80.0) -> None:
    rows = []
    for i, pose in enumerate(poses):
        write_image(root / f"images_{factor}" / f"IMG_{i:04d}.png", seed=i)
        c2w = inv(pose)  # OpenCV axes [right, down, forward]
        r_llff = np.stack([c2w[:3, 1], c2w[:3, 0], -c2w[:3, 2]], axis=1)  # [down, right, backwards]
        hwf = np.array([[H * factor], [W * factor], [focal]])
        m = np.concatenate([r_llff, c2w[:3, 3:4], hwf], axis=1)
        rows.append(np.concatenate([m.ravel(), [1.0 + i, 10.0 + i]]))
    np.save(root / "poses_bounds.npy", np.array(rows))


def test_llff_round_trip(tmp_path: Path) -> None:
    poses = random_poses(10, seed=5)
    write_llff(tmp_path, poses)
    ds = load_dataset(tmp_path, "llff")
    assert [f.name for f in ds.frames] == [f"IMG_{i:04d}" for i in range(10)]
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
    assert ds.frames[0].intrinsics == Intrinsics(10.0, 10.0, W / 2, H / 2, W, H)
    assert ds.test_names == ["IMG_0000", "IMG_0008"]
    assert len(ds.train_names) == 8 and "IMG_0000" not in ds.train_names
    assert ds.extra["bounds"]["IMG_0003"] == (4.0, 13.0)
    assert ds.extra["nerf_scale"] == pytest.approx(1.0 / 0.75)
    json.dumps(ds.extra)  # extra goes into map.json


def test_llff_errors(tmp_path: Path) -> None:
    write_llff(tmp_path, random_poses(3), factor=8)
    with pytest.raises(FileNotFoundError, match="images_4"):
        load_dataset(tmp_path, "llff", downscale=4)
    (tmp_path / "images_8" / "IMG_0002.png").unlink()
    with pytest.raises(DatasetError, match="3 poses but 2 images"):
        load_dataset(tmp_path, "llff")
    np.save(tmp_path / "poses_bounds.npy", np.zeros((2, 15)))
    with pytest.raises(DatasetError, match=r"poses_bounds.npy.*\[N, 17\]"):
        load_dataset(tmp_path, "llff")


# ---------------------------------------------------------------- COLMAP and Mip-NeRF 360


@pytest.mark.parametrize("kind", ["binary", "text"])
def test_colmap_round_trip(tmp_path: Path, kind: str) -> None:
    poses = random_poses(3, seed=6)
    names = ["a.png", "b.jpg", "sub/c.png"]
    for n in names:
        write_image(tmp_path / "images" / n)
    write_colmap_model(tmp_path / "sparse" / "0", names, poses, "PINHOLE", [10.0, 11.0, 4.0, 3.0], (W, H))
    if kind == "text":
        recon = pycolmap.Reconstruction(str(tmp_path / "sparse" / "0"))
        for p in (tmp_path / "sparse" / "0").iterdir():
            p.unlink()
        recon.write_text(str(tmp_path / "sparse" / "0"))
    ds = load_dataset(tmp_path, "colmap")
    assert [f.name for f in ds.frames] == ["a", "b", "sub/c"]
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
    assert ds.frames[2].intrinsics == Intrinsics(10.0, 11.0, 4.0, 3.0, W, H)
    assert ds.train_names is None and ds.test_names is None


def test_colmap_missing_image(tmp_path: Path) -> None:
    write_image(tmp_path / "images" / "a.png")
    write_colmap_model(
        tmp_path / "sparse" / "0", ["a.png", "b.png"], random_poses(2), "PINHOLE", [1, 1, 4, 3], (W, H)
    )
    with pytest.raises(DatasetError, match="b.png"):
        load_dataset(tmp_path, "colmap")


def test_mipnerf360_scales_intrinsics_and_splits(tmp_path: Path) -> None:
    poses = random_poses(10, seed=7)
    names = [f"DSC{i:05d}.JPG" for i in range(10)]
    for n in names:
        write_image(tmp_path / "images_4" / n)  # 8x6 = 32x24 / 4
    write_colmap_model(tmp_path / "sparse" / "0", names, poses, "PINHOLE", [40.0, 44.0, 16.0, 12.0], (32, 24))
    ds = load_dataset(tmp_path, "mipnerf360")
    assert ds.frames[0].intrinsics == Intrinsics(10.0, 11.0, 4.0, 3.0, W, H)
    assert ds.test_names == ["DSC00000", "DSC00008"] and len(ds.train_names) == 8
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
    with pytest.raises(FileNotFoundError, match="images_2"):
        load_dataset(tmp_path, "mipnerf360", downscale=2)


def blob_image(width: int, height: int, center: np.ndarray, sigma: float = 3.0) -> np.ndarray:
    """uint8 grey image with a Gaussian blob at `center` (pixel-centre +0.5 convention)."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    blob = np.exp(-((u - center[0]) ** 2 + (v - center[1]) ** 2) / (2 * sigma**2))
    return np.repeat((255 * blob).astype(np.uint8)[:, :, None], 3, axis=2)


def test_colmap_undistortion(tmp_path: Path) -> None:
    size = (60, 40)
    params = [30.0, 30.0, 20.0, -0.2]  # SIMPLE_RADIAL f, cx, cy, k (barrel)
    camera = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", 30.0, *size)
    camera.params = params
    target = np.array([50.5, 33.5])  # where the blob must land in the undistorted image
    ray = np.array([(target[0] - 30.0) / 30.0, (target[1] - 20.0) / 30.0, 1.0])
    distorted = camera.img_from_cam(ray[None])[0]
    assert np.linalg.norm(distorted - target) > 2.0  # the distortion moves it by pixels
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "a.png"), blob_image(*size, distorted))
    write_colmap_model(tmp_path / "sparse" / "0", ["a.png"], random_poses(1), "SIMPLE_RADIAL", params, size)

    with pytest.raises(DatasetError, match="undistortion is needed"):
        load_dataset(tmp_path, "colmap", undistort=False)
    ds = load_dataset(tmp_path, "colmap", cache_dir=tmp_path / "cache")
    frame = ds.frames[0]
    assert frame.image_path.is_relative_to(tmp_path / "cache")
    assert frame.intrinsics == Intrinsics(30.0, 30.0, 30.0, 20.0, *size)
    assert ds.extra["distortion"]["a"] == [-0.2, 0.0, 0.0, 0.0]
    json.dumps(ds.extra)  # extra goes into map.json
    # Expected: each undistorted pixel centre shows the blob at its distorted position (pycolmap's model).
    u, v = np.meshgrid(np.arange(size[0]) + 0.5, np.arange(size[1]) + 0.5)
    rays = np.stack([(u.ravel() - 30.0) / 30.0, (v.ravel() - 20.0) / 30.0, np.ones(u.size)], axis=1)
    src = camera.img_from_cam(rays)
    expected = np.exp(-((src[:, 0] - distorted[0]) ** 2 + (src[:, 1] - distorted[1]) ** 2) / (2 * 3.0**2))
    got = load_rgb(frame.image_path)[:, :, 0].ravel()
    assert np.abs(got - expected).max() < 0.05  # bilinear + 8-bit error; a half-pixel slip gives ~0.09
    shifted = load_rgb(tmp_path / "images" / "a.png")[:, :, 0]  # sanity: the raw image is far from it
    assert np.abs(shifted.ravel() - expected).max() > 0.3
    # Second load reuses the cached file.
    mtime = frame.image_path.stat().st_mtime_ns
    assert (
        load_dataset(tmp_path, "colmap", cache_dir=tmp_path / "cache").frames[0].image_path.stat().st_mtime_ns
        == mtime
    )


def test_read_points3d_xyz_matches_pycolmap(tmp_path: Path) -> None:
    recon = pycolmap.Reconstruction()
    xyz = np.random.default_rng(8).normal(size=(5, 3))
    for p in xyz:
        recon.add_point3D(p, pycolmap.Track(), np.zeros(3, dtype=np.uint8))
    recon.write_binary(str(tmp_path))
    np.testing.assert_allclose(read_points3d_xyz(tmp_path), xyz)
    (tmp_path / "points3D.bin").unlink()
    recon.write_text(str(tmp_path))
    np.testing.assert_allclose(read_points3d_xyz(tmp_path), xyz, atol=1e-9)


# ---------------------------------------------------------------- nerfstudio / Blender


def nerf_matrix(cam_from_world: np.ndarray) -> list[list[float]]:
    """cam_from_world → NeRF camera-to-world (OpenGL axes: y and z columns flipped)."""
    return (inv(cam_from_world) @ np.diag([1.0, -1.0, -1.0, 1.0])).tolist()


def test_nerfstudio_round_trip(tmp_path: Path) -> None:
    poses = random_poses(3, seed=9)
    frames = []
    for i, pose in enumerate(poses):
        write_image(tmp_path / "images" / f"frame_{i:05d}.png")
        frames.append({"file_path": f"images/frame_{i:05d}.png", "transform_matrix": nerf_matrix(pose)})
    frames[2].update({"fl_x": 7.0, "fl_y": 7.5})  # per-frame intrinsics override the global ones
    meta = {"fl_x": 9.0, "fl_y": 9.5, "cx": 4.1, "cy": 2.9, "w": W, "h": H, "frames": frames}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    ds = load_dataset(tmp_path, "nerfstudio")
    assert [f.name for f in ds.frames] == ["images/frame_00000", "images/frame_00001", "images/frame_00002"]
    for frame, pose in zip(ds.frames, poses, strict=True):
        assert_pose_close(frame.cam_from_world, pose)
    assert ds.frames[0].intrinsics == Intrinsics(9.0, 9.5, 4.1, 2.9, W, H)
    assert ds.frames[2].intrinsics == Intrinsics(7.0, 7.5, 4.1, 2.9, W, H)
    assert ds.train_names is None


def test_blender_split_and_camera_angle(tmp_path: Path) -> None:
    poses = random_poses(4, seed=10)
    angle = 2 * np.arctan(0.5 * W / 10.0)  # focal 10 px
    for split, idx in (("train", [0, 1]), ("val", [2]), ("test", [3])):
        frames = []
        for i in idx:
            write_image(tmp_path / split / f"r_{i}.png")
            frames.append({"file_path": f"./{split}/r_{i}", "transform_matrix": nerf_matrix(poses[i])})
        (tmp_path / f"transforms_{split}.json").write_text(
            json.dumps({"camera_angle_x": angle, "frames": frames})
        )
    ds = load_dataset(tmp_path, "nerfstudio")
    assert ds.train_names == ["train/r_0", "train/r_1"] and ds.test_names == ["test/r_3"]
    assert len(ds.frames) == 4
    by_name = ds.by_name()
    assert_pose_close(by_name["val/r_2"].cam_from_world, poses[2])
    intr = by_name["test/r_3"].intrinsics
    assert intr.fx == pytest.approx(10.0) and intr.fy == pytest.approx(10.0)
    assert (intr.cx, intr.cy, intr.width, intr.height) == (W / 2, H / 2, W, H)


def test_nerfstudio_distortion(tmp_path: Path) -> None:
    write_image(tmp_path / "images" / "a.png")
    meta = {
        "fl_x": 9.0, "fl_y": 9.0, "cx": 4.0, "cy": 3.0, "w": W, "h": H, "k1": 0.1, "k2": 0.0, "p1": 0.01, "p2": 0.0,
        "frames": [{"file_path": "images/a.png", "transform_matrix": nerf_matrix(random_poses(1)[0])}],
    }  # fmt: skip
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="undistortion is needed"):
        load_dataset(tmp_path, "nerfstudio", undistort=False)
    ds = load_dataset(tmp_path, "nerfstudio", cache_dir=tmp_path / "cache")
    assert ds.frames[0].image_path.is_relative_to(tmp_path / "cache") and ds.frames[0].image_path.is_file()
    assert ds.extra["distortion"]["images/a"] == [0.1, 0.0, 0.01, 0.0, 0.0]
    meta["k4"] = 0.01
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="k4"):
        load_dataset(tmp_path, "nerfstudio")


def test_nerfstudio_bad_json(tmp_path: Path) -> None:
    (tmp_path / "transforms.json").write_text('{"frames": [\n{"file_path": 1,}\n]}')
    with pytest.raises(InputError, match=r"transforms.json:2: the transforms file is not valid JSON"):
        load_dataset(tmp_path, "nerfstudio")


# ---------------------------------------------------------------- load_dataset


def test_load_dataset_errors(tmp_path: Path) -> None:
    with pytest.raises(
        InputError, match="valid formats: 7scenes, cambridge, llff, mipnerf360, colmap, nerfstudio"
    ):
        load_dataset(tmp_path, "kitti")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_dataset(tmp_path / "nowhere", "llff")
    with pytest.raises(InputError, match="valid options: downscale"):
        load_dataset(tmp_path, "llff", scale=2)
    with pytest.raises(DatasetError, match="not a 7-Scenes scene"):
        load_dataset(tmp_path, "7scenes")
    assert FORMATS == ("7scenes", "cambridge", "llff", "mipnerf360", "colmap", "nerfstudio", "images")
