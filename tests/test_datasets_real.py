"""Dataset readers on the real data in ../shared/data (7-Scenes redkitchen subset, LLFF fern).

Skipped, with a message saying so, when the data folder is absent (CI always has it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logs.datasets import load_dataset, read_points3d_xyz, select_split
from logs.datasets.images import load_frame

DATA = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()
REDKITCHEN = DATA / "7scenes-redkitchen"
FERN = DATA / "llff-fern"


def need(path: Path) -> Path:
    if not path.is_dir():
        pytest.skip(f"real test data not found at {path} (expected ../shared/data next to the repository)")
    return path


def test_redkitchen() -> None:
    ds = load_dataset(need(REDKITCHEN), "7scenes")
    assert len(ds.frames) == 100
    assert ds.frames[0].name == "frame-000000" and ds.frames[-1].name == "frame-000990"
    for frame in ds.frames:
        r = frame.cam_from_world[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-10)
        assert np.linalg.det(r) == pytest.approx(1.0)
    intr = ds.frames[0].intrinsics
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (
        525.0,
        525.0,
        320.0,
        240.0,
        640,
        480,
    )

    frame = ds.by_name()["frame-000020"]
    stored = np.loadtxt(REDKITCHEN / "frame-000020.pose.txt")  # camera-to-world
    t = frame.cam_from_world
    center = -t[:3, :3].T @ t[:3, 3]
    np.testing.assert_allclose(center, stored[:3, 3], atol=1e-12)
    np.testing.assert_allclose(t[:3, :3].T, stored[:3, :3], atol=1e-3)  # up to the re-orthonormalisation

    mapping, queries = select_split(ds)
    assert len(mapping) == 50 and len(queries) == 50
    assert all(int(f.name[-6:]) % 20 == 0 for f in mapping)
    few, queries10 = select_split(ds, train_count=10)
    assert len(few) == 10 and few[0].name == "frame-000000" and few[-1].name == "frame-000980"
    assert names_of(queries10) == names_of(queries)

    rgb, depth, intr2 = load_frame(frame, downscale=2)
    assert rgb.shape == (240, 320, 3) and depth.shape == (240, 320) and intr2.fx == pytest.approx(262.5)
    valid = depth[depth > 0]
    assert valid.size > 0.5 * depth.size and 0.3 < np.median(valid) < 6.0  # metres, indoor


def names_of(frames: list) -> list[str]:
    return [f.name for f in frames]


def test_fern_frames_and_intrinsics() -> None:
    ds = load_dataset(need(FERN), "llff")
    assert len(ds.frames) == 20
    assert ds.frames[0].name == "IMG_4026"
    intr = ds.frames[0].intrinsics
    assert intr.fx == pytest.approx(3260.526 / 8, rel=1e-6) and intr.fy == intr.fx
    assert (intr.cx, intr.cy, intr.width, intr.height) == (252.0, 189.0, 504, 378)
    assert ds.test_names == ["IMG_4026", "IMG_4034", "IMG_4042"]
    near = min(n for n, _ in ds.extra["bounds"].values())
    assert ds.extra["nerf_scale"] == pytest.approx(1.0 / (0.75 * near))


def test_fern_points_in_front_of_cameras() -> None:
    """Axis-conversion sanity: the COLMAP points the poses came from are in front of (and seen by) each camera.

    pycolmap.Reconstruction cannot load this model (no images.bin), so the points are read directly.
    """
    ds = load_dataset(need(FERN), "llff")
    xyz = read_points3d_xyz(FERN / "sparse" / "0")
    assert len(xyz) == 10091
    for frame in ds.frames:
        t = frame.cam_from_world
        assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)  # a mirrored axis would be a reflection
        cam = xyz @ t[:3, :3].T + t[:3, 3]
        in_front = cam[:, 2] > 0
        assert in_front.mean() > 0.9, frame.name
        uv = cam[in_front] @ frame.intrinsics.matrix().T
        uv = uv[:, :2] / uv[:, 2:]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < 504) & (uv[:, 1] >= 0) & (uv[:, 1] < 378)
        assert inside.mean() > 0.9, frame.name  # a swapped or flipped axis would throw most points out
