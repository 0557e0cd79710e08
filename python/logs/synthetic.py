"""A built-in synthetic dataset with exact ground truth: a textured room rendered by the core.

The ground-truth map is `_core.synthetic_room` (flat, mostly opaque Gaussians on the walls of a box with a
multi-scale colour pattern), sampled where the trajectory looks, so every view is covered. A camera moves along a gentle arc looking at the far wall; frames alternate between
mapping and query views and are written in the flat 7-Scenes layout (`frame-NNNNNN.color.png`, `.depth.png`
in millimetres, `.pose.txt` camera-to-world), so the ordinary dataset reader, split (mapping = index multiple
of 20, queries = 10 mod 20) and every pipeline stage run on it unchanged.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from logs import _core
from logs.datasets.base import Intrinsics
from logs.datasets.sevenscenes import DEPTH_INTRINSICS_FILE
from logs.fileio import write_png, write_text
from logs.geometry import SH_C0, camera_of

DEMO_INTRINSICS = Intrinsics(fx=260.0, fy=260.0, cx=160.0, cy=120.0, width=320, height=240)


def _look_at(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam_from_world of a camera at `center` looking at `target`, image y pointing down (world −y up)."""
    z = target - center
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = -rot @ center
    return pose


def trajectory(num_frames: int) -> list[np.ndarray]:
    """cam_from_world poses along an arc inside the room, looking at the far wall (z = 6)."""
    poses = []
    for t in np.linspace(0.0, 1.0, num_frames):
        center = np.array([-0.9 + 1.8 * t, 0.15 * np.sin(3.0 * t), 0.3 + 0.6 * t])
        target = np.array([0.6 * np.sin(2.0 * t) - 0.3, 0.2 * np.cos(4.0 * t), 6.0])
        poses.append(_look_at(center, target))
    return poses


def ground_truth_map(count: int = 300_000, seed: int = 0) -> _core.Gaussians:
    """The room's Gaussians, sampled on the walls seen from five points of the trajectory with a camera wider
    than the dataset's, so every view is covered densely."""
    wide = _core.Camera(160.0, 160.0, 200.0, 150.0, 400, 300)
    parts = [
        _core.synthetic_room(count // 5, 3, wide, pose, seed=seed + k) for k, pose in enumerate(trajectory(5))
    ]
    arrays = {
        name: np.concatenate([getattr(g, name) for g in parts])
        for name in ("means", "log_scales", "quats", "raw_opacities", "sh")
    }
    # Blocky brightness texture (random per 12 cm cell) on top of the smooth pattern: corners for SIFT.
    cells = np.floor(arrays["means"] / 0.12).astype(np.int64)
    key = (cells * np.array([73856093, 19349663, 83492791])).sum(axis=1)
    factor = np.random.default_rng(seed).uniform(0.35, 1.35, 1 << 16)[key % (1 << 16)]
    color = np.clip((SH_C0 * arrays["sh"][:, 0] + 0.5) * factor[:, None], 0.02, 0.98)
    arrays["sh"][:, 0] = (color - 0.5) / SH_C0
    return _core.Gaussians(**arrays)


def write_dataset(root: Path, num_mapping: int = 12, seed: int = 0, count: int = 300_000) -> Intrinsics:
    """Render the room along the trajectory into `root` (flat 7-Scenes layout); returns the intrinsics."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    gt = ground_truth_map(count, seed)
    intr = DEMO_INTRINSICS
    camera = camera_of(intr)
    poses = trajectory(2 * num_mapping - 1)
    # The depth is rendered by the colour camera: say so, or the reader would assume 7-Scenes' depth camera.
    write_text(root / DEPTH_INTRINSICS_FILE, _matrix_text(intr.matrix()))
    for k, pose in enumerate(poses):
        out = _core.render(gt, camera, pose, background=(0.5, 0.5, 0.5))
        stem = f"frame-{10 * k:06d}"
        write_png(root / f"{stem}.color.png", (np.clip(out.color, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))
        depth = out.depth / np.maximum(out.occupancy, 1e-6)
        depth_mm = np.where(out.occupancy > 0.5, np.round(depth * 1000.0), 0).astype(np.uint16)
        write_png(root / f"{stem}.depth.png", depth_mm)
        write_text(root / f"{stem}.pose.txt", _matrix_text(np.linalg.inv(pose)))
    return intr


def _matrix_text(matrix: np.ndarray) -> str:
    buffer = io.StringIO()
    np.savetxt(buffer, matrix, fmt="%.17g")
    return buffer.getvalue()
