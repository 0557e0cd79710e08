"""Microsoft 7-Scenes reader (RGB-D, KinectFusion ground-truth poses).

Layouts:
- official: ``<root>/seq-XX/frame-NNNNNN.color.png | .depth.png | .pose.txt`` with ``TrainSplit.txt`` and
  ``TestSplit.txt`` (lines like ``sequence1`` → ``seq-01``). Frame names ``seq-01/frame-000000``; the split
  files give `train_names` / `test_names` (missing split files → no split).
- flat (as in /work/shared/data/7scenes-redkitchen): ``<root>/frame-NNNNNN.color.jpg|.color.png``,
  ``.depth.png``, ``.pose.txt``, no split files. Frame names ``frame-000020``. The suggested split of that
  data is provided as the dataset's split: frames whose frame NUMBER is a multiple of `flat_split_every`
  (default 20) map, the others are queries; `flat_split_every=None` gives no split.

Conventions:
- ``.pose.txt`` is a 4x4 camera-to-world matrix (world_from_cam, metres, OpenCV camera axes). It is slightly
  non-orthonormal; `cam_from_world_from_pose_file` re-orthonormalises the rotation by SVD and inverts. This is
  the ONE conversion of this reader.
- Colour intrinsics default to fx = fy = 525, cx = 320, cy = 240 (the values DSAC*, ACE and LoGS use for the
  colour camera; NOT the 585 of camera-intrinsics.txt, which describes the depth camera). Override with
  `intrinsics` (an `Intrinsics`, or (fx, fy, cx, cy) at the image size). Image size is read from the first
  colour image (all 7-Scenes frames share it).
- Depth ``.depth.png`` is uint16 millimetres, 0 and 65535 = no depth → `depth_scale` = 1000. The depth camera
  is not registered to the colour camera (a known 7-Scenes property): it has fx = fy = 585 (the scene's
  ``camera-intrinsics.txt``, else that nominal value; override with `depth_intrinsics`), and the poses are
  its poses (KinectFusion tracked the depth). Frames carry those as `Frame.depth_intrinsics`, and
  `datasets.images.load_frame_depth` resamples the depth onto the colour grid taking the two cameras to share
  their centre: measured on redkitchen, depth maps of frames 20 apart agree within 2 cm on 80 % of the pixels
  at f = 585 against 64 % at the colour camera's 525, and a constant colour-from-depth offset estimated from
  the SfM tracks is below 1 cm / 0.2°; fitted to the colour frames' SIFT matches it explains none of the
  poses' epipolar error (`scripts/epipolar_consistency.py --offset`), so the colour frames keep the given
  poses. Read unregistered, depth edges sit up to 33 px off the colour edges.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import DatasetError, InputError
from ..fileio import read_text
from ..geometry import invert, repair_rotation
from ._common import check_unique, image_size, intrinsics_from_arg
from .base import Dataset, Frame, Intrinsics

DEFAULT_COLOR_INTRINSICS = (525.0, 525.0, 320.0, 240.0)  # fx, fy, cx, cy of the colour camera
# fx, fy, cx, cy of the depth camera, used when the scene has no camera-intrinsics.txt
NOMINAL_DEPTH_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
DEPTH_INTRINSICS_FILE = "camera-intrinsics.txt"  # 3x3 K of the depth camera
DEPTH_SCALE = 1000.0  # depth png units per metre
_FRAME_RE = re.compile(r"^frame-(\d+)\.pose\.txt$")
_SPLIT_LINE_RE = re.compile(r"^sequence\s*(\d+)$", re.IGNORECASE)


def read_pose_file(path: Path) -> np.ndarray:
    """The raw 4x4 matrix of a ``.pose.txt`` file (camera-to-world as stored)."""
    try:
        values = np.array(read_text(path, "pose file").split(), dtype=np.float64)
    except ValueError as e:
        raise DatasetError(f"{path}: pose file holds a non-number ({e})") from None
    if values.size != 16:
        raise DatasetError(f"{path}: pose file must hold 16 numbers (a 4x4 matrix), found {values.size}")
    matrix = values.reshape(4, 4)
    if not np.all(np.isfinite(matrix)):
        raise DatasetError(f"{path}: pose matrix has non-finite entries")
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise DatasetError(f"{path}: last row of the pose matrix must be 0 0 0 1, got {matrix[3].tolist()}")
    return matrix


def cam_from_world_from_pose_file(world_from_cam: np.ndarray, where: str = "pose") -> np.ndarray:
    """7-Scenes camera-to-world 4x4 (OpenCV axes) → cam_from_world 4x4, rotation re-orthonormalised."""
    c2w = np.eye(4)
    c2w[:3, :3] = repair_rotation(world_from_cam[:3, :3], where)
    c2w[:3, 3] = world_from_cam[:3, 3]
    return invert(c2w)


def _color_path(stem: Path) -> Path | None:
    for suffix in (".color.png", ".color.jpg"):
        path = stem.with_name(stem.name + suffix)
        if path.is_file():
            return path
    return None


def _read_split_file(path: Path) -> list[str]:
    """Sequence folder names (``seq-01``) listed in a TrainSplit.txt / TestSplit.txt."""
    sequences = []
    for lineno, line in enumerate(read_text(path, "split file").splitlines(), start=1):
        text = line.strip()
        if not text:
            continue
        match = _SPLIT_LINE_RE.match(text)
        if match is None:
            raise DatasetError(f"{path}:{lineno}: expected a line like 'sequence1', got {text!r}")
        sequences.append(f"seq-{int(match.group(1)):02d}")
    return sequences


def _first_color(folder: Path) -> Path:
    """Colour image of the first frame of `folder` (to read the image size)."""
    for pose_path in sorted(folder.glob("frame-*.pose.txt")):
        color = _color_path(pose_path.with_name(pose_path.name[: -len(".pose.txt")]))
        if color is not None:
            return color
    raise DatasetError(f"{folder}: no frame-NNNNNN.color.png/.color.jpg with a .pose.txt")


def read_depth_intrinsics(root: Path) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of the depth camera from ``root/camera-intrinsics.txt`` (a 3x3 K), else the nominal ones."""
    path = root / DEPTH_INTRINSICS_FILE
    if not path.is_file():
        return NOMINAL_DEPTH_INTRINSICS
    try:
        k = np.array(read_text(path, "intrinsics file").split(), dtype=np.float64)
    except ValueError as e:
        raise DatasetError(f"{path}: intrinsics file holds a non-number ({e})") from None
    if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        raise DatasetError(f"{path}: expected a 3x3 calibration matrix with positive focal lengths")
    return float(k[0]), float(k[4]), float(k[2]), float(k[5])


def _frames_in(
    folder: Path, prefix: str, intrinsics: Intrinsics, depth_intrinsics: Intrinsics
) -> list[Frame]:
    """Frames of one folder of frame-NNNNNN.* files, named `prefix` + ``frame-NNNNNN``."""
    frames = []
    for pose_path in sorted(folder.glob("frame-*.pose.txt")):
        if _FRAME_RE.match(pose_path.name) is None:
            continue
        stem = pose_path.with_name(pose_path.name[: -len(".pose.txt")])
        color = _color_path(stem)
        if color is None:
            raise DatasetError(f"{pose_path}: no colour image {stem.name}.color.png or .color.jpg next to it")
        depth = stem.with_name(stem.name + ".depth.png")
        pose = cam_from_world_from_pose_file(read_pose_file(pose_path), str(pose_path))
        frames.append(
            Frame(
                name=prefix + stem.name,
                image_path=color,
                intrinsics=intrinsics,
                cam_from_world=pose,
                depth_path=depth if depth.is_file() else None,
                depth_scale=DEPTH_SCALE,
                depth_intrinsics=depth_intrinsics,
            )
        )
    return frames


def load_sevenscenes(
    root: Path,
    *,
    intrinsics: Intrinsics | Sequence[float] | None = None,
    depth_intrinsics: Intrinsics | Sequence[float] | None = None,
    flat_split_every: int | None = 20,
) -> Dataset:
    """Read a 7-Scenes scene folder (official ``seq-XX/`` layout or the flat one); see the module doc."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"7-Scenes folder not found: {root}")
    flat = any(root.glob("frame-*.pose.txt"))
    sequences = sorted(p for p in root.glob("seq-*") if p.is_dir())
    if not flat and not sequences:
        raise DatasetError(f"{root}: no frame-*.pose.txt files and no seq-XX folders: not a 7-Scenes scene")

    # Image size from the first colour image; the intrinsics object is shared by all frames.
    width, height = image_size(_first_color(root if flat else sequences[0]))
    intr = intrinsics_from_arg(
        intrinsics if intrinsics is not None else DEFAULT_COLOR_INTRINSICS, width, height
    )
    depth_intr = intrinsics_from_arg(
        depth_intrinsics if depth_intrinsics is not None else read_depth_intrinsics(root),
        width,
        height,
    )

    train_names = test_names = None
    if flat:
        frames = _frames_in(root, "", intr, depth_intr)  # sorted by name
        if flat_split_every is not None:
            if flat_split_every < 1:
                raise InputError(f"flat_split_every must be >= 1 or None, got {flat_split_every}")
            numbers = {f.name: int(f.name.split("-")[1]) for f in frames}
            train_names = [n for n, k in numbers.items() if k % flat_split_every == 0]
            test_names = [n for n, k in numbers.items() if k % flat_split_every != 0]
    else:
        frames = []
        for seq in sequences:  # sorted by name: seq-01/... < seq-02/...
            frames.extend(_frames_in(seq, seq.name + "/", intr, depth_intr))
        train_file, test_file = root / "TrainSplit.txt", root / "TestSplit.txt"
        if train_file.is_file() and test_file.is_file():
            train_seqs, test_seqs = _read_split_file(train_file), _read_split_file(test_file)
            for seq in train_seqs + test_seqs:
                if not (root / seq).is_dir():
                    raise DatasetError(f"{root}: split files list {seq} but there is no folder {root / seq}")
            train_names = [f.name for f in frames if f.name.split("/")[0] in train_seqs]
            test_names = [f.name for f in frames if f.name.split("/")[0] in test_seqs]
    if not frames:
        raise DatasetError(f"{root}: no frames found")
    check_unique((f.name for f in frames), str(root))
    return Dataset(
        root=root,
        format="7scenes",
        frames=frames,
        train_names=train_names,
        test_names=test_names,
        extra={
            "layout": "flat" if flat else "official",
            "intrinsics_source": "default" if intrinsics is None else "argument",
            "depth_intrinsics": [depth_intr.fx, depth_intr.fy, depth_intr.cx, depth_intr.cy],
        },
    )
