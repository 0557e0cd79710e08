"""Small helpers shared by the dataset readers (private: not part of the public API).

- `image_size(path)`: (width, height) from the image header (Pillow, no pixel decoding).
- `list_images(folder)`: image files of a folder (known suffixes), sorted by name.
- `intrinsics_from_arg(value, width, height)`: an `Intrinsics` or a (fx, fy, cx, cy) sequence → `Intrinsics`.
- `check_unique(names, where)`: DatasetError when two frames would share a name.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from ..errors import DatasetError, InputError
from .base import Intrinsics
from .images import IMAGE_SUFFIXES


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
