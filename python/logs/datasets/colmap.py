"""COLMAP model reader: any sparse model (text or binary, read by pycolmap.Reconstruction) + an images folder.

Contract:
- Model folder: `model_dir` if given, else the first of ``<root>/sparse/0``, ``<root>/sparse``, ``<root>``
  holding cameras.bin/.txt. Images folder: `images_dir` if given (absolute, or relative to root), else
  ``<root>/images``. Image paths are ``images_dir / image.name``; a missing image raises DatasetError.
- Frames: every registered image (unregistered ones are skipped and counted in extra["unregistered"]),
  name = ``image.name`` without its image suffix (``seq1/frame00001.png`` → ``seq1/frame00001``), sorted.
- Poses: COLMAP already stores cam_from_world in OpenCV axes. In pycolmap 4.2.1 ``image.cam_from_world()`` is a
  METHOD returning a Rigid3d whose ``.matrix()`` is [3, 4] (a property in older pycolmap; both are accepted);
  `cam_from_world_from_rigid3d` is this reader's one conversion (3x4 → 4x4 float64).
- Intrinsics: SIMPLE_PINHOLE / PINHOLE directly; SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV have distortion:
  with `undistort=True` (default) undistorted PNG copies are written to `cache_dir` (default
  ``<root>/.logs_cache/undistorted``) and the frames point at them, with the same pinhole K (see undistort.py);
  with `undistort=False` a DatasetError says undistortion is needed. Other models raise DatasetError.
  When the image on disk is not the camera's size (e.g. ``images_4/``), K is scaled by (W_img / W_cam,
  H_img / H_cam), the pixel-centre-consistent rescaling (distortion coefficients are scale-free).
- Split: none, unless `test_every` = k: test_names = every k-th frame by sorted name (indices 0, k, 2k, ...),
  train_names = the others.
- extra: "model_dir", "images_dir", "camera_models" {name: model}, "distortion" {name: OpenCV coefficients}
  for distorted frames, "undistorted_into" (cache folder) when images were undistorted.
- `read_points3d_xyz(model_dir)`: point positions [N, 3] float64 straight from points3D.bin/.txt, usable
  when pycolmap cannot load the model (pycolmap.Reconstruction refuses a model without images.bin, as the
  LLFF fern model, and points whose tracks name missing images).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pycolmap

from ..errors import DatasetError, InputError
from ..fileio import read_text
from ._common import check_unique, image_size
from .base import Dataset, Frame, Intrinsics
from .images import strip_image_suffix
from .undistort import opencv_distortion, undistort_frames


def cam_from_world_from_rigid3d(rigid: pycolmap.Rigid3d | Callable[[], pycolmap.Rigid3d]) -> np.ndarray:
    """pycolmap Rigid3d (cam_from_world, OpenCV axes), or the method returning it → 4x4 float64."""
    if callable(rigid):  # image.cam_from_world is a method in pycolmap 4.x, a Rigid3d property in older ones
        rigid = rigid()
    out = np.eye(4)
    out[:3, :4] = np.asarray(rigid.matrix(), dtype=np.float64)
    return out


def find_model_dir(root: Path) -> Path:
    """The folder holding the COLMAP model under `root` (sparse/0, sparse, or root itself)."""
    for candidate in (root / "sparse" / "0", root / "sparse", root):
        if (candidate / "cameras.bin").is_file() or (candidate / "cameras.txt").is_file():
            return candidate
    raise DatasetError(f"{root}: no COLMAP model (cameras.bin/.txt) in sparse/0, sparse or the folder itself")


def read_reconstruction(model_dir: Path) -> pycolmap.Reconstruction:
    """pycolmap.Reconstruction of a text or binary model folder, errors turned into DatasetError."""
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise FileNotFoundError(f"COLMAP model folder not found: {model_dir}")
    check_image_quaternions(model_dir)
    try:
        return pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # pycolmap raises plain RuntimeError/ValueError/IndexError with its C++ message
        raise DatasetError(f"{model_dir}: pycolmap cannot read the COLMAP model ({e})") from None


def check_image_quaternions(model_dir: Path) -> None:
    """DatasetError naming the image whose rotation quaternion in images.txt / images.bin is zero or not finite
    (pycolmap would silently read it as the identity)."""
    text, binary = model_dir / "images.txt", model_dir / "images.bin"
    if text.is_file():
        data_lines = [
            (n, line)
            for n, line in enumerate(read_text(text, "COLMAP images file").splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")
        ]
        for lineno, line in data_lines[::2]:  # each image line is followed by its 2D points line
            fields = line.split()
            try:
                q = [float(v) for v in fields[1:5]]
            except ValueError:
                raise DatasetError(
                    f"{text}:{lineno}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'"
                ) from None
            _check_quaternion(q, f"{text}:{lineno}")
    elif binary.is_file():
        data = binary.read_bytes()
        try:
            (count,) = struct.unpack_from("<Q", data, 0)
            offset = 8
            for _ in range(count):
                image_id, *q = struct.unpack_from("<i4d", data, offset)
                end = data.index(b"\0", offset + 64)
                _check_quaternion(q, f"{binary}: image {image_id}")
                (num_points,) = struct.unpack_from("<Q", data, end + 1)
                offset = end + 9 + 24 * num_points
        except (struct.error, ValueError):
            raise DatasetError(f"{binary}: file is truncated or not a COLMAP images.bin") from None


def _check_quaternion(q: list[float], where: str) -> None:
    if len(q) != 4 or not np.all(np.isfinite(q)) or float(np.linalg.norm(q)) < 1e-12:
        raise DatasetError(f"{where}: the rotation quaternion {q} is zero or not finite")


def camera_intrinsics(
    camera: pycolmap.Camera, width: int, height: int, where: str = "camera"
) -> tuple[Intrinsics, tuple[float, ...]]:
    """(pinhole Intrinsics at an image size of width x height, OpenCV distortion coefficients or ())."""
    fx, fy, cx, cy, coeffs = opencv_distortion(camera.model.name, list(camera.params), where)
    sx, sy = width / camera.width, height / camera.height
    return Intrinsics(fx * sx, fy * sy, cx * sx, cy * sy, width, height), coeffs


def resolve_undistortion(
    root: Path,
    frames: list[Frame],
    distortion: dict[str, tuple[float, ...]],
    undistort: bool,
    cache_dir: Path | None,
) -> tuple[list[Frame], dict]:
    """Undistort the distorted frames into the cache (or refuse); returns the frames and extra entries."""
    if not distortion:
        return frames, {}
    if not undistort:
        first = next(iter(distortion))
        raise DatasetError(
            f"{root}: {len(distortion)} image(s) have lens distortion (e.g. {first}: {distortion[first]}); "
            "undistortion is needed: pass undistort=True (writes undistorted copies to cache_dir)"
        )
    cache = Path(cache_dir) if cache_dir is not None else root / ".logs_cache" / "undistorted"
    frames = undistort_frames(frames, distortion, cache)
    return frames, {"distortion": {k: list(v) for k, v in distortion.items()}, "undistorted_into": str(cache)}


def load_colmap(
    root: Path,
    *,
    model_dir: Path | None = None,
    images_dir: Path | None = None,
    undistort: bool = True,
    cache_dir: Path | None = None,
    test_every: int | None = None,
) -> Dataset:
    """Read a COLMAP model and its images; see the module doc."""
    return _load(root, model_dir, images_dir, undistort, cache_dir, test_every, "colmap")


def _load(
    root: Path,
    model_dir: Path | None,
    images_dir: Path | None,
    undistort: bool,
    cache_dir: Path | None,
    test_every: int | None,
    format_name: str,
) -> Dataset:
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset folder not found: {root}")
    model = Path(root / model_dir) if model_dir is not None else find_model_dir(root)
    images = Path(root / images_dir) if images_dir is not None else root / "images"
    if not images.is_dir():
        raise FileNotFoundError(f"images folder not found: {images}")
    if test_every is not None and test_every < 1:
        raise InputError(f"test_every must be >= 1 or None, got {test_every}")
    recon = read_reconstruction(model)

    frames: list[Frame] = []
    distortion: dict[str, tuple[float, ...]] = {}
    camera_models: dict[str, str] = {}
    unregistered = 0
    for image in recon.images.values():
        if not getattr(image, "has_pose", getattr(image, "registered", True)):
            unregistered += 1
            continue
        path = images / image.name
        if not path.is_file():
            raise DatasetError(f"{model}: image {image.name} of the model is missing from {images}")
        camera = recon.cameras[image.camera_id]
        width, height = image_size(path)
        intr, coeffs = camera_intrinsics(camera, width, height, f"{model}: camera {image.camera_id}")
        name = strip_image_suffix(image.name)
        frames.append(Frame(name, path, intr, cam_from_world_from_rigid3d(image.cam_from_world)))
        camera_models[name] = camera.model.name
        if coeffs:
            distortion[name] = coeffs
    if not frames:
        raise DatasetError(f"{model}: the COLMAP model has no registered image")
    frames.sort(key=lambda f: f.name)
    check_unique((f.name for f in frames), str(model))
    frames, extra = resolve_undistortion(root, frames, distortion, undistort, cache_dir)

    train_names = test_names = None
    if test_every is not None:
        names = [f.name for f in frames]
        test_names = names[::test_every]
        train_names = [n for i, n in enumerate(names) if i % test_every != 0]
    extra.update(
        {
            "model_dir": str(model),
            "images_dir": str(images),
            "camera_models": camera_models,
            "unregistered": unregistered,
        }
    )
    return Dataset(root, format_name, frames, train_names, test_names, extra)


def read_points3d_xyz(model_dir: Path) -> np.ndarray:
    """[N, 3] float64 positions of the model's points3D.bin (or points3D.txt), without pycolmap."""
    model_dir = Path(model_dir)
    binary, text = model_dir / "points3D.bin", model_dir / "points3D.txt"
    if binary.is_file():
        data = binary.read_bytes()
        try:
            (count,) = struct.unpack_from("<Q", data, 0)
            offset = 8
            xyz = np.empty((count, 3))
            for i in range(count):
                # point3D_id u64, xyz 3*f64, rgb 3*u8, error f64, track length u64, track 2*u32 each
                xyz[i] = struct.unpack_from("<3d", data, offset + 8)
                (track_length,) = struct.unpack_from("<Q", data, offset + 43)
                offset += 51 + 8 * track_length
        except struct.error:
            raise DatasetError(f"{binary}: file is truncated or not a COLMAP points3D.bin") from None
        return xyz
    if text.is_file():
        rows = []
        for lineno, line in enumerate(read_text(text, "COLMAP points file").splitlines(), start=1):
            if not line.strip() or line.startswith("#"):
                continue
            try:
                rows.append([float(v) for v in line.split()[1:4]])
            except ValueError:
                raise DatasetError(f"{text}:{lineno}: expected 'POINT3D_ID X Y Z ...'") from None
        return np.array(rows, dtype=np.float64).reshape(-1, 3)
    raise FileNotFoundError(f"no points3D.bin or points3D.txt in {model_dir}")
