"""Undistortion of images with lens distortion into a cache folder, so every `Frame` is a plain pinhole view.

Contract:
- Distortion is described by OpenCV coefficients `(k1, k2, p1, p2[, k3[, k4, k5, k6]])` in normalised camera
  coordinates; `opencv_distortion(model_name, params)` converts COLMAP's camera models (SIMPLE_PINHOLE,
  PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV) to (Intrinsics-ready fx, fy, cx, cy, coefficients).
  Fisheye and other models raise DatasetError.
- `undistort_frames(frames, coeffs_by_name, cache_dir)` writes, for every frame with non-zero coefficients,
  an undistorted PNG of its colour image (bilinear) — and of its depth image when it has one (nearest, values
  kept) — and returns the frames re-pointed at those files. The undistorted image keeps the SAME pinhole K
  and size (no cropping, no new principal point): border pixels that see outside the original image are 0.
  Pixel centres follow the package convention (+0.5): OpenCV's integer-centred maps get cx - 0.5, cy - 0.5.
- Files are cached under `cache_dir/<key>/<frame name>.png` where key hashes K, size and coefficients; a file
  newer than its source is reused. Writes are atomic (temp file + rename).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import DatasetError, OutputError
from ..fileio import write_bytes
from .base import Frame, Intrinsics
from .images import decode_image

# COLMAP camera model → (number of params, function params → (fx, fy, cx, cy, opencv coeffs)).
_COLMAP_MODELS = {
    "SIMPLE_PINHOLE": (3, lambda p: (p[0], p[0], p[1], p[2], ())),
    "PINHOLE": (4, lambda p: (p[0], p[1], p[2], p[3], ())),
    "SIMPLE_RADIAL": (4, lambda p: (p[0], p[0], p[1], p[2], (p[3], 0.0, 0.0, 0.0))),
    "RADIAL": (5, lambda p: (p[0], p[0], p[1], p[2], (p[3], p[4], 0.0, 0.0))),
    "OPENCV": (8, lambda p: (p[0], p[1], p[2], p[3], tuple(p[4:8]))),
    "FULL_OPENCV": (12, lambda p: (p[0], p[1], p[2], p[3], tuple(p[4:12]))),
}
SUPPORTED_COLMAP_MODELS = tuple(_COLMAP_MODELS)


def opencv_distortion(
    model_name: str, params: Sequence[float], where: str = "camera"
) -> tuple[float, float, float, float, tuple[float, ...]]:
    """(fx, fy, cx, cy, OpenCV coefficients) of a COLMAP camera model; () when it has no distortion."""
    if model_name not in _COLMAP_MODELS:
        raise DatasetError(
            f"{where}: camera model {model_name} is not supported (supported: {', '.join(_COLMAP_MODELS)})"
        )
    count, convert = _COLMAP_MODELS[model_name]
    values = [float(v) for v in params]
    if len(values) != count:
        raise DatasetError(f"{where}: camera model {model_name} needs {count} parameters, got {len(values)}")
    fx, fy, cx, cy, coeffs = convert(values)
    coeffs = tuple(float(c) for c in coeffs)
    if not (np.isfinite([fx, fy, cx, cy, *coeffs]).all() and fx > 0 and fy > 0):
        raise DatasetError(
            f"{where}: camera parameters {values} need positive focal lengths and finite values"
        )
    if not any(coeffs):
        coeffs = ()
    return fx, fy, cx, cy, coeffs


def _cv_matrix(intrinsics: Intrinsics) -> np.ndarray:
    """K in OpenCV's integer-pixel-centre convention."""
    return np.array(
        [
            [intrinsics.fx, 0.0, intrinsics.cx - 0.5],
            [0.0, intrinsics.fy, intrinsics.cy - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


def undistortion_maps(intrinsics: Intrinsics, coeffs: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps [H, W] float32 giving, per undistorted pixel, where to sample the distorted image."""
    k = _cv_matrix(intrinsics)
    return cv2.initUndistortRectifyMap(
        k,
        np.asarray(coeffs, dtype=np.float64),
        None,
        k,
        (intrinsics.width, intrinsics.height),
        cv2.CV_32FC1,
    )


def _cache_key(intrinsics: Intrinsics, coeffs: Sequence[float]) -> str:
    text = repr((intrinsics, tuple(float(c) for c in coeffs)))
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _write_remapped(
    src: Path, dst: Path, maps: tuple[np.ndarray, np.ndarray], interpolation: int, size: tuple[int, int]
) -> None:
    if dst.is_file() and dst.stat().st_mtime >= src.stat().st_mtime:
        return
    data = decode_image(src, "unchanged")
    if (data.shape[1], data.shape[0]) != size:
        raise DatasetError(
            f"{src}: image is {data.shape[1]}x{data.shape[0]} but its camera is {size[0]}x{size[1]}"
        )
    out = cv2.remap(data, maps[0], maps[1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    ok, encoded = cv2.imencode(".png", out)
    if not ok:
        raise DatasetError(f"{src}: cannot encode the undistorted image")
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(dst, encoded.tobytes())
    except (OSError, OutputError) as e:
        raise DatasetError(
            f"cannot write the undistorted image {dst} ({e}); pass another cache_dir to the reader"
        ) from None


def undistort_frames(
    frames: Sequence[Frame], coeffs_by_name: dict[str, Sequence[float]], cache_dir: Path
) -> list[Frame]:
    """Frames whose images are undistorted copies in `cache_dir` (frames without distortion unchanged)."""
    cache_dir = Path(cache_dir)
    maps_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    out: list[Frame] = []
    for frame in frames:
        coeffs = tuple(coeffs_by_name.get(frame.name, ()))
        if not any(coeffs):
            out.append(frame)
            continue
        intr = frame.intrinsics
        key = _cache_key(intr, coeffs)
        if key not in maps_cache:
            maps_cache[key] = undistortion_maps(intr, coeffs)
        maps = maps_cache[key]
        size = (intr.width, intr.height)
        image_dst = cache_dir / key / "images" / f"{frame.name}.png"
        _write_remapped(frame.image_path, image_dst, maps, cv2.INTER_LINEAR, size)
        depth_dst = None
        if frame.depth_path is not None:
            if frame.depth_path.suffix.lower() == ".npy":
                raise DatasetError(f"{frame.depth_path}: undistortion of .npy depth maps is not supported")
            depth_dst = cache_dir / key / "depth" / f"{frame.name}.png"
            _write_remapped(frame.depth_path, depth_dst, maps, cv2.INTER_NEAREST, size)
        out.append(replace(frame, image_path=image_dst, depth_path=depth_dst))
    return out
