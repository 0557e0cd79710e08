"""Small helpers shared by the dataset readers (private: not part of the public API).

- `orthonormalize(R, where)`: nearest rotation (SVD) of an almost-rotation read from a file; a matrix that is
  far from a rotation (or a reflection) raises DatasetError naming `where`.
- `rigid_inverse(T)`: inverse of a 4x4 rigid transform (no general matrix inversion).
- `image_size(path)`: (width, height) from the image header (Pillow, no pixel decoding).
- `list_images(folder)`: image files of a folder (known suffixes), sorted by name.
- `intrinsics_from_arg(value, width, height)`: an `Intrinsics` or a (fx, fy, cx, cy) sequence → `Intrinsics`.
- `check_unique(names, where)`: DatasetError when two frames would share a name.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import DatasetError, InputError
from .base import Intrinsics
from .images import IMAGE_SUFFIXES

# How far (max abs entry of R^T R - I) a stored rotation may be from orthonormal before it is rejected.
ORTHONORMAL_TOLERANCE = 0.05


def orthonormalize(rotation: np.ndarray, where: str) -> np.ndarray:
    """The rotation nearest to `rotation` [3, 3] in the Frobenius norm (U V^T of its SVD)."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise DatasetError(f"{where}: rotation is not a finite 3x3 matrix: {r.tolist()}")
    deviation = float(np.abs(r.T @ r - np.eye(3)).max())
    if deviation > ORTHONORMAL_TOLERANCE:
        raise DatasetError(f"{where}: rotation is not orthonormal (max |R^T R - I| = {deviation:.3g})")
    u, _, vt = np.linalg.svd(r)
    nearest = u @ vt
    if np.linalg.det(nearest) < 0:
        raise DatasetError(f"{where}: rotation is a reflection (determinant < 0)")
    return nearest


def rigid_inverse(transform: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform [R | t] → [R^T | -R^T t]."""
    r = transform[:3, :3]
    t = transform[:3, 3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t
    return out


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, read from its header."""
    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except FileNotFoundError:
        raise DatasetError(f"{path}: image file is missing") from None
    except (UnidentifiedImageError, OSError) as e:
        raise DatasetError(f"{path}: cannot read the image header ({e})") from None


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside `folder` (by suffix, case-insensitive), sorted by file name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def intrinsics_from_arg(value: Intrinsics | Sequence[float], width: int, height: int) -> Intrinsics:
    """An `Intrinsics` as given (its size must match the images), or (fx, fy, cx, cy) at this image size."""
    if isinstance(value, Intrinsics):
        if (value.width, value.height) != (width, height):
            raise InputError(
                f"intrinsics are for {value.width}x{value.height} images but the images are {width}x{height}"
            )
        return value
    try:
        fx, fy, cx, cy = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"intrinsics must be an Intrinsics or (fx, fy, cx, cy), got {value!r}") from None
    if not (fx > 0 and fy > 0):
        raise InputError(f"intrinsics focal lengths must be positive, got fx={fx}, fy={fy}")
    return Intrinsics(fx, fy, cx, cy, width, height)


def check_unique(names: Iterable[str], where: str) -> None:
    """Raise DatasetError naming the first duplicated frame name."""
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise DatasetError(f"{where}: two images map to the same frame name {name!r}")
        seen.add(name)
