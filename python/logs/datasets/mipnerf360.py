"""Mip-NeRF 360 reader: the scene's COLMAP model ``sparse/0`` + the downscaled images ``images_N/``.

Contract:
- Images from ``<root>/images_<downscale>/`` (``<root>/images/`` when downscale = 1); default downscale 4
  (the usual choice for the outdoor scenes; the indoor ones are usually run at 2). The file names are those of
  the model (``images_N`` holds resized copies under the same names).
- Everything else is the COLMAP reader (colmap.py): cam_from_world from the model, intrinsics of the model's
  camera scaled to the actual image size (≈ 1/N; exactly W_img / W_cam and H_img / H_cam), distortion
  undistorted into a cache or refused, frame names = image names without suffix.
- Split: the Mip-NeRF 360 / 3DGS convention, test_names = every 8th image by sorted name (indices 0, 8, 16,
  ...), train_names = the others.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .base import Dataset
from .colmap import _load

TEST_EVERY = 8


def load_mipnerf360(
    root: Path, *, downscale: int = 4, undistort: bool = True, cache_dir: Path | None = None
) -> Dataset:
    """Read a Mip-NeRF 360 scene folder; see the module doc."""
    if not (isinstance(downscale, int) and downscale >= 1):
        raise InputError(f"downscale must be an integer >= 1, got {downscale!r}")
    root = Path(root)
    folder = "images" if downscale == 1 else f"images_{downscale}"
    if root.is_dir() and not (root / folder).is_dir():
        available = sorted(p.name for p in root.glob("images*") if p.is_dir())
        raise FileNotFoundError(
            f"images folder not found: {root / folder} (available: {available or 'none'})"
        )
    dataset = _load(root, None, Path(folder), undistort, cache_dir, TEST_EVERY, "mipnerf360")
    dataset.extra["downscale"] = downscale
    return dataset
