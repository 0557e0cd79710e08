"""NeRF / nerfstudio / Instant-NGP ``transforms*.json`` reader (Blender synthetic scenes included).

Contract:
- Input: a folder with ``transforms.json`` (nerfstudio / Instant-NGP), or with Blender-style
  ``transforms_train.json`` [+ ``transforms_val.json``] [+ ``transforms_test.json``], or the path of one
  ``.json`` file. Paths in ``file_path`` are relative to the json's folder; a path without suffix that does not
  exist gets ``.png`` (Blender writes ``./train/r_0``).
- Frame names: ``file_path`` without ``./`` and without its image suffix (``images/frame_00001``,
  ``train/r_0``).
- Split: Blender files give train_names (transforms_train) and test_names (transforms_test); val frames are
  loaded but in neither list. A single transforms.json gives no split, unless it holds nerfstudio's
  ``train_filenames`` / ``test_filenames`` lists.
- Poses: ``transform_matrix`` is camera-to-world in OpenGL/NeRF camera axes (x right, y up, z back);
  `cam_from_world_from_nerf` (this reader's one conversion) flips the y and z columns to OpenCV axes,
  re-orthonormalises the rotation and inverts. The world frame is kept as stored (nerfstudio's
  ``applied_transform`` is recorded in extra but not undone).
- Intrinsics: per frame, else global: ``fl_x`` [``fl_y`` = fl_x], ``cx`` [w/2], ``cy`` [h/2], ``w``, ``h`` (the
  image's own size when absent), or Blender's ``camera_angle_x`` [``camera_angle_y``]: f = 0.5 w / tan(0.5
  angle). Pixel centres at +0.5 (nerfstudio's convention, as ours). When the image on disk is not w x h, K is
  scaled to it.
- Distortion (``camera_model`` OPENCV, the default): ``k1 k2 k3 p1 p2`` → undistorted PNG copies in
  `cache_dir` (default ``<json folder>/.logs_cache/undistorted``) with the same K, or DatasetError with
  `undistort=False`. ``k4`` (nerfstudio's r^8 term, which OpenCV lacks) and non-zero distortion of
  OPENCV_FISHEYE / EQUIRECTANGULAR cameras raise DatasetError.
- Depth: optional ``depth_file_path`` per frame; stored value / metre = 1 / `depth_unit_scale_factor`
  (nerfstudio's default 1e-3: millimetres).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import DatasetError, InputError
from ..fileio import read_json
from ..geometry import invert, repair_rotation
from ._common import check_unique, image_size
from .base import Dataset, Frame, Intrinsics
from .colmap import resolve_undistortion
from .images import strip_image_suffix

_OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
_PINHOLE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE")


def cam_from_world_from_nerf(c2w_opengl: np.ndarray, where: str = "transform_matrix") -> np.ndarray:
    """NeRF camera-to-world (3x4 or 4x4, OpenGL axes x right, y up, z back) → 4x4 cam_from_world (OpenCV)."""
    m = np.asarray(c2w_opengl, dtype=np.float64)
    c2w = np.eye(4)
    c2w[:3, :4] = m[:3, :4]
    c2w = c2w @ _OPENGL_TO_OPENCV  # columns: x, -y, -z
    c2w[:3, :3] = repair_rotation(c2w[:3, :3], where)
    return invert(c2w)


def _read_json(path: Path) -> dict:
    data = read_json(path, "transforms file")
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise DatasetError(f"{path}: expected a JSON object with a 'frames' list")
    return data


def _number(meta: dict, frame: dict, key: str, where: str) -> float | None:
    value = frame.get(key, meta.get(key))
    if value is None:
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: '{key}' must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise DatasetError(f"{where}: '{key}' is not finite")
    return value


def _intrinsics(meta: dict, frame: dict, image: Path, where: str) -> tuple[Intrinsics, tuple[float, ...]]:
    """(pinhole intrinsics at the size of `image`, OpenCV distortion coefficients or ())."""
    img_w, img_h = image_size(image)
    w = _number(meta, frame, "w", where) or float(img_w)
    h = _number(meta, frame, "h", where) or float(img_h)
    fx = _number(meta, frame, "fl_x", where)
    fy = _number(meta, frame, "fl_y", where)
    if fx is None:
        angle_x = _number(meta, frame, "camera_angle_x", where)
        if angle_x is None:
            raise DatasetError(
                f"{where}: no intrinsics: needs 'fl_x' (nerfstudio) or 'camera_angle_x' (Blender)"
            )
        fx = 0.5 * w / math.tan(0.5 * angle_x)
        angle_y = _number(meta, frame, "camera_angle_y", where)
        if fy is None and angle_y is not None:
            fy = 0.5 * h / math.tan(0.5 * angle_y)
    fy = fx if fy is None else fy
    cx = _number(meta, frame, "cx", where)
    cy = _number(meta, frame, "cy", where)
    cx = w / 2.0 if cx is None else cx
    cy = h / 2.0 if cy is None else cy
    sx, sy = img_w / w, img_h / h
    intr = Intrinsics(fx * sx, fy * sy, cx * sx, cy * sy, img_w, img_h)

    k = {key: _number(meta, frame, key, where) or 0.0 for key in ("k1", "k2", "k3", "k4", "p1", "p2")}
    model = str(frame.get("camera_model", meta.get("camera_model", "OPENCV")))
    if not any(k.values()):
        return intr, ()
    if model not in _PINHOLE_MODELS:
        raise DatasetError(f"{where}: camera_model {model} with distortion is not supported (only OPENCV)")
    if k["k4"]:
        raise DatasetError(f"{where}: distortion k4 (r^8 term) is not supported by the OpenCV undistortion")
    return intr, (k["k1"], k["k2"], k["p1"], k["p2"], k["k3"])


def _image_path(folder: Path, file_path: str, where: str) -> Path:
    path = folder / file_path
    if not path.is_file() and path.suffix == "" and path.with_name(path.name + ".png").is_file():
        path = path.with_name(path.name + ".png")
    if not path.is_file():
        raise DatasetError(f"{where}: image file {path} not found")
    return path


def _frames_of(
    json_path: Path, depth_unit_scale_factor: float
) -> tuple[list[Frame], dict[str, tuple[float, ...]], dict]:
    meta = _read_json(json_path)
    folder = json_path.parent
    frames, distortion = [], {}
    for i, entry in enumerate(meta["frames"]):
        where = f"{json_path}: frames[{i}]"
        if not isinstance(entry, dict) or "file_path" not in entry or "transform_matrix" not in entry:
            raise DatasetError(f"{where}: needs 'file_path' and 'transform_matrix'")
        try:
            matrix = np.array(entry["transform_matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"{where}: transform_matrix is not a numeric matrix") from None
        if matrix.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(matrix)):
            raise DatasetError(f"{where}: transform_matrix must be a finite 4x4 or 3x4 matrix")
        path = _image_path(folder, str(entry["file_path"]), where)
        name = strip_image_suffix(str(entry["file_path"]))
        intr, coeffs = _intrinsics(meta, entry, path, where)
        depth_path = None
        if entry.get("depth_file_path"):
            depth_path = folder / str(entry["depth_file_path"])
            if not depth_path.is_file():
                raise DatasetError(f"{where}: depth file {depth_path} not found")
        frames.append(
            Frame(
                name=name,
                image_path=path,
                intrinsics=intr,
                cam_from_world=cam_from_world_from_nerf(matrix, where),
                depth_path=depth_path,
                depth_scale=1.0 / depth_unit_scale_factor,
            )
        )
        if coeffs:
            distortion[name] = coeffs
    return frames, distortion, meta


def load_nerfstudio(
    root: Path,
    *,
    undistort: bool = True,
    cache_dir: Path | None = None,
    depth_unit_scale_factor: float = 1e-3,
) -> Dataset:
    """Read a transforms.json (or Blender transforms_{train,val,test}.json) dataset; see the module doc."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"nerfstudio dataset not found: {root}")
    if not depth_unit_scale_factor > 0:
        raise InputError(f"depth_unit_scale_factor must be positive, got {depth_unit_scale_factor}")
    if root.is_file():
        json_files = {"all": root}
        root = root.parent
    elif (root / "transforms.json").is_file():
        json_files = {"all": root / "transforms.json"}
    elif (root / "transforms_train.json").is_file():
        json_files = {
            split: root / f"transforms_{split}.json"
            for split in ("train", "val", "test")
            if (root / f"transforms_{split}.json").is_file()
        }
    else:
        raise FileNotFoundError(f"no transforms.json or transforms_train.json in {root}")

    frames: list[Frame] = []
    distortion: dict[str, tuple[float, ...]] = {}
    names_by_split: dict[str, list[str]] = {}
    extra: dict = {"json_files": {k: str(v) for k, v in json_files.items()}}
    for split, path in json_files.items():
        split_frames, split_distortion, meta = _frames_of(path, depth_unit_scale_factor)
        frames += split_frames
        distortion.update(split_distortion)
        names_by_split[split] = sorted(f.name for f in split_frames)
        if "applied_transform" in meta:
            extra["applied_transform"] = meta["applied_transform"]
        for key in ("train_filenames", "test_filenames"):
            if isinstance(meta.get(key), list):
                names_by_split[key.split("_")[0]] = sorted(strip_image_suffix(str(n)) for n in meta[key])
    if not frames:
        raise DatasetError(f"{root}: the transforms files list no frame")
    check_unique((f.name for f in frames), str(root))
    known = {f.name for f in frames}
    for split in ("train", "test"):
        unknown = [n for n in names_by_split.get(split, []) if n not in known]
        if unknown:
            raise DatasetError(f"{root}: {split}_filenames names unknown frames, e.g. {unknown[:3]}")
    frames.sort(key=lambda f: f.name)
    frames, undistort_extra = resolve_undistortion(root, frames, distortion, undistort, cache_dir)
    extra.update(undistort_extra)
    return Dataset(root, "nerfstudio", frames, names_by_split.get("train"), names_by_split.get("test"), extra)
