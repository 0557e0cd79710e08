"""Test helper: frames of the shared 7-Scenes redkitchen data at half size (320x240), written to a folder."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from logs.datasets.base import Frame, Intrinsics
from logs.datasets.sevenscenes import NOMINAL_DEPTH_INTRINSICS

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
AVAILABLE = (DATA / "frame-000000.pose.txt").exists()
MISSING_REASON = f"7-Scenes redkitchen data not found at {DATA}"


def half_size_frame(index: int, out_dir: Path) -> Frame:
    """Frame ``index`` of redkitchen with its colour image resized to 320x240 into ``out_dir`` (the depth
    stays as stored, with its own camera's intrinsics, as the 7-Scenes reader gives it)."""
    name = f"frame-{index:06d}"
    world_from_cam = np.loadtxt(DATA / f"{name}.pose.txt")
    u, _, vt = np.linalg.svd(world_from_cam[:3, :3])
    world_from_cam[:3, :3] = u @ vt
    world_from_cam[3] = [0, 0, 0, 1]
    image = cv2.imread(str(DATA / f"{name}.color.jpg"))
    path = out_dir / f"{name}.png"
    cv2.imwrite(str(path), cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA))
    return Frame(
        name=name,
        image_path=path,
        intrinsics=Intrinsics(525.0, 525.0, 320.0, 240.0, 640, 480).scaled(0.5),
        cam_from_world=np.linalg.inv(world_from_cam),
        depth_path=DATA / f"{name}.depth.png",
        depth_intrinsics=Intrinsics(*NOMINAL_DEPTH_INTRINSICS, 640, 480),
    )
