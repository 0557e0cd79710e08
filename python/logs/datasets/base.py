"""What every dataset reader returns: frames with `cam_from_world` poses in OpenCV axes.

Each reader converts its dataset's own convention (camera-to-world, OpenGL/NeRF or LLFF axes, centre +
quaternion) to `cam_from_world` in exactly one place; everything downstream sees only these types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels of the image as stored on disk (pixel centres at +0.5)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        """The 3x3 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics of the image resized by `factor` (0.5 = half size), pixel-centre consistent."""
        from ..geometry import scaled_size

        width, height = scaled_size(self.width, self.height, factor)
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height)


@dataclass(frozen=True)
class Frame:
    """One posed image of a dataset.

    `name` is the image's name as the dataset spells it (e.g. ``frame-000020`` for the flat 7-Scenes layout,
    ``seq-01/frame-000000`` for the official one, ``IMG_4026`` for LLFF); names are unique within a dataset
    and are what pose files, split lists and evaluation match on.
    """

    name: str
    image_path: Path
    intrinsics: Intrinsics
    cam_from_world: (
        np.ndarray
    )  # [4, 4] float64, OpenCV axes; None-free: readers without poses do not build Frames
    depth_path: Path | None = None
    depth_scale: float = 1000.0  # stored depth value per metre (7-Scenes: millimetres)
    # Intrinsics of the depth image when its camera is not the colour camera's (same optical centre and axes
    # assumed, e.g. 7-Scenes); None = the depth is registered to the colour image already.
    depth_intrinsics: Intrinsics | None = None


@dataclass
class Dataset:
    """A set of posed frames plus the dataset's own train/test split when it has one."""

    root: Path
    format: str
    frames: list[Frame]
    train_names: list[str] | None = None  # the dataset's official mapping split, if any
    test_names: list[str] | None = None  # the dataset's official query split, if any
    extra: dict = field(default_factory=dict)  # reader-specific facts worth recording in map.json

    def by_name(self) -> dict[str, Frame]:
        return {f.name: f for f in self.frames}
