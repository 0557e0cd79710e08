"""A tiny synthetic scene for the eval / report / render tests: a Gaussian room, a map directory and a
nerfstudio-format dataset whose images are renders of the room (so a render at the true pose matches)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from logs import _core
from logs.datasets import Intrinsics
from logs.geometry import exp_se3, invert
from logs.mapdir import MapInfo, MappingView

WIDTH, HEIGHT = 64, 48
INTRINSICS = Intrinsics(60.0, 60.0, 32.0, 24.0, WIDTH, HEIGHT)


def camera(intr: Intrinsics = INTRINSICS) -> _core.Camera:
    return _core.Camera(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)


def make_room(count: int = 20000, seed: int = 1) -> _core.Gaussians:
    return _core.synthetic_room(count, 3, camera(), np.eye(4), seed)


def view_poses(n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` cam_from_world poses near the identity (inside the room, looking roughly forward)."""
    rng = np.random.default_rng(seed)
    return [exp_se3(np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.1, 0.1, 3)])) for _ in range(n)]


def write_map(
    map_dir: Path,
    gaussians: _core.Gaussians,
    mapping: dict[str, np.ndarray],
    intr: Intrinsics = INTRINSICS,
) -> Path:
    map_dir.mkdir(parents=True, exist_ok=True)
    gaussians.save(map_dir / "gaussians.ply")
    views = [MappingView(name, intr, pose.tolist()) for name, pose in mapping.items()]
    MapInfo("/nowhere", "nerfstudio", {}, views, []).save(map_dir)
    return map_dir


def write_nerfstudio_dataset(
    root: Path,
    gaussians: _core.Gaussians,
    poses: dict[str, np.ndarray],
    test_names: list[str],
    intr: Intrinsics = INTRINSICS,
) -> Path:
    """Render each pose into ``root/images/<name>.png`` and write ``transforms.json`` (OpenGL c2w)."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    frames = []
    for name, cam_from_world in poses.items():
        color = _core.render(gaussians, camera(intr), cam_from_world).color
        rgb = (np.clip(color, 0, 1) * 255 + 0.5).astype(np.uint8)
        cv2.imwrite(str(root / "images" / f"{name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        c2w = invert(cam_from_world) @ np.diag([1.0, -1.0, -1.0, 1.0])
        frames.append({"file_path": f"images/{name}.png", "transform_matrix": c2w.tolist()})
    meta = {
        "camera_model": "PINHOLE",
        "fl_x": intr.fx,
        "fl_y": intr.fy,
        "cx": intr.cx,
        "cy": intr.cy,
        "w": intr.width,
        "h": intr.height,
        "frames": frames,
        "train_filenames": [f"images/{n}.png" for n in poses if n not in test_names],
        "test_filenames": [f"images/{n}.png" for n in test_names],
    }
    (root / "transforms.json").write_text(json.dumps(meta))
    return root
