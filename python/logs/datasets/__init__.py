"""Dataset readers: every format becomes a `Dataset` of `Frame`s with cam_from_world poses in OpenCV axes.

`load_dataset(path, format, **options)` dispatches on the format name:

- ``7scenes``    → sevenscenes.load_sevenscenes (intrinsics, flat_split_every)
- ``cambridge``  → cambridge.load_cambridge (intrinsics, colmap_model, undistort, cache_dir)
- ``llff``       → llff.load_llff (downscale)
- ``mipnerf360`` → mipnerf360.load_mipnerf360 (downscale, undistort, cache_dir)
- ``colmap``     → colmap.load_colmap (model_dir, images_dir, undistort, cache_dir, test_every)
- ``nerfstudio`` → nerfstudio.load_nerfstudio (undistort, cache_dir, depth_unit_scale_factor)

Errors: an unknown format or option → InputError listing the valid ones; a missing path → FileNotFoundError
naming it; a malformed file → DatasetError naming the file and the problem (with the line number where it
applies). Splits: `select_split` (split.py); pixels: `load_rgb`, `load_depth`, `load_frame` (images.py).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path

from ..errors import InputError
from .base import Dataset, Frame, Intrinsics
from .cambridge import load_cambridge
from .colmap import load_colmap, read_points3d_xyz
from .images import load_depth, load_frame, load_rgb, strip_image_suffix
from .llff import load_llff
from .mipnerf360 import load_mipnerf360
from .nerfstudio import load_nerfstudio
from .sevenscenes import load_sevenscenes
from .split import select_split
from .unposed import load_unposed

READERS: dict[str, Callable[..., Dataset]] = {
    "7scenes": load_sevenscenes,
    "cambridge": load_cambridge,
    "llff": load_llff,
    "mipnerf360": load_mipnerf360,
    "colmap": load_colmap,
    "nerfstudio": load_nerfstudio,
    "images": load_unposed,  # a plain folder without poses: incremental SfM first
}
FORMATS = tuple(READERS)


def load_dataset(path: Path | str, format: str, **options: object) -> Dataset:
    """Read the dataset at `path` in `format` (one of FORMATS) with the reader's keyword `options`."""
    reader = READERS.get(str(format).lower())
    if reader is None:
        raise InputError(f"unknown dataset format {format!r}; valid formats: {', '.join(FORMATS)}")
    accepted = [p for p in inspect.signature(reader).parameters if p != "root"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise InputError(
            f"unknown option(s) {', '.join(unknown)} for format {format}; valid options: {', '.join(accepted)}"
        )
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"dataset path not found: {path}")
    return reader(path, **options)


__all__ = [
    "FORMATS",
    "Dataset",
    "Frame",
    "Intrinsics",
    "load_cambridge",
    "load_unposed",
    "load_colmap",
    "load_dataset",
    "load_depth",
    "load_frame",
    "load_llff",
    "load_mipnerf360",
    "load_nerfstudio",
    "load_rgb",
    "load_sevenscenes",
    "read_points3d_xyz",
    "select_split",
    "strip_image_suffix",
]
