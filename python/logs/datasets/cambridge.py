"""Cambridge Landmarks reader (PoseNet's outdoor scenes: KingsCollege, ShopFacade, ...).

Contract:
- ``<root>/dataset_train.txt`` and ``<root>/dataset_test.txt`` (both required): 3 header lines, then one line
  per image ``seqN/frameXXXXX.png X Y Z W P Q R``. They give the frames and the official split
  (train_names / test_names). Frame names drop the image suffix: ``seq1/frame00001``.
- Pose convention: X Y Z is the camera CENTRE in the world, W P Q R the quaternion (w, x, y, z) of the
  world-to-camera rotation R_cw, as in the VisualSFM NVM model the files were exported from (NVM stores
  "quaternion WXYZ" of the camera rotation and the camera centre). So cam_from_world = [R_cw | -R_cw c].
  This matches published readers (e.g. CambridgeDataloader-style loaders build [R | -R t] from these fields
  and invert it to get camera-to-world). `cam_from_world_from_cambridge` is this reader's one conversion.
- Intrinsics are NOT in the text files; one of these is REQUIRED:
  * `intrinsics`: an `Intrinsics` or (fx, fy, cx, cy) in pixels of the images on disk (all images share it;
    the images are used as stored, without undistortion);
  * a COLMAP model of the scene (e.g. hloc's / Sattler's re-triangulated Cambridge models): `colmap_model`
    (a folder, absolute or relative to root) or, when not given, ``<root>/sparse/0`` / ``<root>/sparse`` if
    present. Each image's camera is looked up by image name and scaled to the image size on disk; distorted
    models (SIMPLE_RADIAL, ...) are undistorted into `cache_dir` (see colmap.py) unless `undistort=False`,
    which raises. An explicit `intrinsics` wins over a model. Poses always come from the text files.
  Without either a DatasetError says what is missing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..fileio import read_text
from ..geometry import quat_to_rotmat, repair_rotation
from ._common import check_unique, image_size, intrinsics_from_arg
from .base import Dataset, Frame, Intrinsics
from .colmap import camera_intrinsics, find_model_dir, read_reconstruction, resolve_undistortion
from .images import strip_image_suffix

HEADER_LINES = 3


def cam_from_world_from_cambridge(
    center: Sequence[float], quat_wxyz: Sequence[float], where: str = "pose"
) -> np.ndarray:
    """Camera centre c (world) + quaternion wxyz of R_cw → 4x4 cam_from_world [R_cw | -R_cw c]."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    if not np.linalg.norm(q) > 1e-12:
        raise DatasetError(f"{where}: quaternion has zero norm")
    r = repair_rotation(quat_to_rotmat(q), where)
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = -r @ np.asarray(center, dtype=np.float64)
    return out


def read_pose_list(path: Path) -> list[tuple[str, np.ndarray]]:
    """(image file name, cam_from_world) for each data line of a dataset_train.txt / dataset_test.txt."""
    if not path.is_file():
        raise FileNotFoundError(f"Cambridge pose list not found: {path}")
    out = []
    for lineno, line in enumerate(read_text(path, "Cambridge pose list").splitlines(), start=1):
        if lineno <= HEADER_LINES or not line.strip():
            continue
        parts = line.split()
        if len(parts) != 8:
            raise DatasetError(f"{path}:{lineno}: expected 'image X Y Z W P Q R', got {len(parts)} fields")
        try:
            values = [float(v) for v in parts[1:]]
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: pose fields must be numbers: {line.strip()!r}") from None
        if not np.all(np.isfinite(values)):
            raise DatasetError(f"{path}:{lineno}: pose has non-finite values")
        out.append((parts[0], cam_from_world_from_cambridge(values[:3], values[3:], f"{path}:{lineno}")))
    return out


def load_cambridge(
    root: Path,
    *,
    intrinsics: Intrinsics | Sequence[float] | None = None,
    colmap_model: Path | None = None,
    undistort: bool = True,
    cache_dir: Path | None = None,
) -> Dataset:
    """Read a Cambridge Landmarks scene folder; see the module doc (intrinsics or a COLMAP model required)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"Cambridge Landmarks folder not found: {root}")
    train = read_pose_list(root / "dataset_train.txt")
    test = read_pose_list(root / "dataset_test.txt")
    train_names = [strip_image_suffix(f) for f, _ in train]
    test_names = [strip_image_suffix(f) for f, _ in test]
    both = sorted(set(train_names) & set(test_names))
    if both:
        raise DatasetError(
            f"{root}: {len(both)} image(s) are in both dataset_train.txt and dataset_test.txt: {both[:3]}"
        )
    check_unique(train_names + test_names, str(root))

    recon = None
    model_dir = None
    if intrinsics is None:
        if colmap_model is not None:
            model_dir = root / colmap_model
        else:
            try:
                model_dir = find_model_dir(root)
            except DatasetError:
                raise DatasetError(
                    f"{root}: Cambridge Landmarks pose files carry no intrinsics: pass intrinsics=(fx, fy, cx, cy) "
                    "or colmap_model=<folder of a COLMAP model of the scene> (none found in sparse/0 or sparse)"
                ) from None
        recon = read_reconstruction(model_dir)
        by_image_name = {im.name: im for im in recon.images.values()}

    frames = []
    distortion: dict[str, tuple[float, ...]] = {}
    shared: Intrinsics | None = None
    for file_name, pose in train + test:
        path = root / file_name
        if not path.is_file():
            raise DatasetError(f"{root}: image {file_name} listed in the pose files is missing")
        name = strip_image_suffix(file_name)
        if recon is None:
            if shared is None:
                shared = intrinsics_from_arg(intrinsics, *image_size(path))
            intr = shared
        else:
            image = by_image_name.get(file_name)
            if image is None:
                raise DatasetError(f"{model_dir}: the COLMAP model has no image named {file_name}")
            camera = recon.cameras[image.camera_id]
            intr, coeffs = camera_intrinsics(
                camera, *image_size(path), f"{model_dir}: camera {image.camera_id}"
            )
            if coeffs:
                distortion[name] = coeffs
        frames.append(Frame(name, path, intr, pose))
    if not frames:
        raise DatasetError(f"{root}: dataset_train.txt and dataset_test.txt list no image")
    frames.sort(key=lambda f: f.name)
    frames, extra = resolve_undistortion(root, frames, distortion, undistort, cache_dir)
    extra["intrinsics_source"] = "argument" if recon is None else str(model_dir)
    return Dataset(root, "cambridge", frames, sorted(train_names), sorted(test_names), extra)
