"""LLFF reader (forward-facing scenes such as fern): ``poses_bounds.npy`` + ``images_<N>/``.

Contract:
- ``poses_bounds.npy``: float [N_images, 17]; row i belongs to the i-th image in sorted file-name order. The
  first 15 numbers are a 3x5 matrix [R | c | hwf]: R's columns are the camera axes in the world in LLFF order
  [down, right, backwards], c the camera centre (so [R | c] is camera-to-world), hwf = (height, width, focal)
  at FULL resolution; then near, far (scene depth bounds of that view).
- Images from ``<root>/images_<downscale>/`` (``<root>/images/`` for downscale = 1), default downscale 8.
  Frame names are the file stems (``IMG_4026``). The number of images must equal the number of rows.
- Intrinsics (as LLFF's and NeRF's loaders): fx = fy = focal / downscale, cx = W / 2, cy = H / 2 where W x H is
  the actual image size (pixel centres at +0.5). The images must be (W_full / N, H_full / N) within a pixel.
- `cam_from_world_from_llff` is this reader's one conversion: OpenCV camera-to-world axes are
  [R[:,1], R[:,0], -R[:,2]] (right, down, forward), re-orthonormalised, then inverted.
- Poses are NOT rescaled. extra["bounds"] = {name: (near, far)} and extra["nerf_scale"] = 1 / (0.75 *
  min(near)), the factor NeRF applies to LLFF scenes (evaluation thresholds are in those units).
- Split: LLFF has no official split. The LLFF / NeRF convention (``llffhold = 8``) is used: test_names =
  every 8th image in sorted order (indices 0, 8, 16, ...), train_names = the others.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DatasetError, InputError
from ..geometry import invert, repair_rotation
from ._common import check_unique, image_size, list_images
from .base import Dataset, Frame, Intrinsics

TEST_EVERY = 8  # LLFF/NeRF "llffhold"


def cam_from_world_from_llff(pose: np.ndarray, where: str = "pose") -> np.ndarray:
    """LLFF [R | c] (3x4 or 3x5, camera-to-world, axes [down, right, backwards]) → 4x4 cam_from_world."""
    r = np.asarray(pose, dtype=np.float64)[:3, :3]
    c = np.asarray(pose, dtype=np.float64)[:3, 3]
    c2w = np.eye(4)
    c2w[:3, :3] = repair_rotation(np.stack([r[:, 1], r[:, 0], -r[:, 2]], axis=1), where)
    c2w[:3, 3] = c
    return invert(c2w)


def load_llff(root: Path, *, downscale: int = 8) -> Dataset:
    """Read an LLFF scene folder; see the module doc."""
    if not (isinstance(downscale, int) and downscale >= 1):
        raise InputError(f"downscale must be an integer >= 1, got {downscale!r}")
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"LLFF folder not found: {root}")
    poses_file = root / "poses_bounds.npy"
    if not poses_file.is_file():
        raise FileNotFoundError(f"LLFF poses file not found: {poses_file}")
    try:
        rows = np.load(poses_file, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DatasetError(f"{poses_file}: cannot read ({e})") from None
    if not isinstance(rows, np.ndarray) or rows.dtype.kind not in "fiu":
        raise DatasetError(f"{poses_file}: expected one numeric array of shape [N, 17]")
    if rows.ndim != 2 or rows.shape[1] != 17:
        raise DatasetError(f"{poses_file}: expected an array of shape [N, 17], got {list(rows.shape)}")
    rows = rows.astype(np.float64)
    if not np.all(np.isfinite(rows)):
        bad = int(np.nonzero(~np.all(np.isfinite(rows), axis=1))[0][0])
        raise DatasetError(f"{poses_file}: row {bad} has non-finite values")

    folder = root / ("images" if downscale == 1 else f"images_{downscale}")
    if not folder.is_dir():
        available = sorted(p.name for p in root.glob("images*") if p.is_dir())
        raise FileNotFoundError(f"images folder not found: {folder} (available: {available or 'none'})")
    paths = list_images(folder)
    if len(paths) != len(rows):
        raise DatasetError(f"{poses_file}: {len(rows)} poses but {len(paths)} images in {folder}")
    names = [p.stem for p in paths]
    check_unique(names, str(folder))

    width, height = image_size(paths[0])
    full_h, full_w, focal = (float(v) for v in rows[0, :15].reshape(3, 5)[:, 4])
    if abs(full_w / downscale - width) > 1.0 or abs(full_h / downscale - height) > 1.0:
        raise DatasetError(
            f"{folder}: images are {width}x{height} but hwf says {full_w:g}x{full_h:g} / {downscale} "
            f"= {full_w / downscale:g}x{full_h / downscale:g}"
        )
    intr = Intrinsics(focal / downscale, focal / downscale, width / 2.0, height / 2.0, width, height)

    frames = []
    bounds = {}
    for i, (name, path) in enumerate(zip(names, paths, strict=True)):
        pose = rows[i, :15].reshape(3, 5)
        frames.append(
            Frame(name, path, intr, cam_from_world_from_llff(pose, f"{poses_file} row {i} ({name})"))
        )
        bounds[name] = (float(rows[i, 15]), float(rows[i, 16]))
    min_near = float(rows[:, 15].min())
    if not min_near > 0:
        raise DatasetError(f"{poses_file}: near bounds must be positive, smallest is {min_near}")
    return Dataset(
        root=root,
        format="llff",
        frames=frames,
        train_names=[n for i, n in enumerate(names) if i % TEST_EVERY != 0],
        test_names=names[::TEST_EVERY],
        extra={
            "bounds": bounds,
            "nerf_scale": 1.0 / (0.75 * min_near),
            "downscale": downscale,
            "full_hwf": (float(full_h), float(full_w), float(focal)),
        },
    )
