"""Render a map at a pose into a PNG: colour, depth or occupancy.

Usage: ``python -m logs render MAP_DIR (--pose "qw qx qy qz tx ty tz" | --pose-file POSES.txt --name NAME |
--view MAPPING_IMAGE_NAME) [--intrinsics "fx fy cx cy" --size WxH] [--output color|depth|occupancy]
[--colormap [NAME]] [--downscale S] [--background "r g b"] [--min-occupancy O] --out FILE.png``

Contract:
- ``MAP_DIR`` is a logs map directory (``gaussians.ply`` + ``map.json``); a bare ``.ply`` file or a folder
  holding only ``gaussians.ply`` (a map trained by another 3DGS tool) works too when the camera comes from
  ``--intrinsics``/``--size`` and the pose from ``--pose``/``--pose-file``.
- The pose is ``cam_from_world``: ``--pose`` as in a pose-file line (wxyz quaternion, normalised, then the
  translation), ``--pose-file`` + ``--name`` looks a name up in a pose file, ``--view`` takes the pose (and, by
  default, the camera) of a mapping image recorded in ``map.json``. Names match as written or after
  `strip_image_suffix` (``frame-000020.color.png`` finds ``frame-000020``).
- Camera: ``--intrinsics "fx fy cx cy"`` with ``--size WxH`` (both or neither), else the ``--view``'s camera,
  else the map's first mapping camera. ``--downscale S`` (>= 1) renders at ``Intrinsics.scaled(1 / S)``
  (the size `datasets.load_rgb(..., downscale=S)` gives).
- Output: ``color`` → 8-bit RGB PNG (clipped to [0, 1]); ``depth`` → 16-bit PNG of the expected depth
  ``D / O`` in millimetres, rounded, 0 where the occupancy ``O`` is below ``--min-occupancy`` (default 0.5)
  and clipped to 65534 mm (65535 reads as "no depth"; `datasets.load_depth(path, 1000)` reads it back in
  metres); with ``--colormap [NAME]`` (default turbo) an 8-bit RGB preview instead, near = the 2nd and far
  = the 98th percentile of the valid depths, invalid pixels black; ``occupancy`` → 8-bit grey ``round(255 O)``.
- Everything is checked before rendering; the PNG is written atomically and only after the render
  succeeded, so an error (exit status 2 with one line on stderr) leaves no output file.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from logs import _core
from logs.datasets import Intrinsics, strip_image_suffix
from logs.errors import InputError
from logs.fileio import (
    MAP_BYTES_PER_FILE_BYTE,
    RENDER_BYTES_PER_PIXEL,
    check_distinct,
    check_memory,
    check_output_file,
    write_png,
)
from logs.geometry import check_pose, pose_from_qt
from logs.mapdir import GAUSSIANS, MAP_JSON, Map, MapInfo
from logs.options import float_at_least, fraction
from logs.poses import read_poses

OUTPUTS = ("color", "depth", "occupancy")
DEFAULT_COLORMAP = "turbo"
DEPTH_MAX_MM = 65534  # 65535 means "no depth" to logs.datasets.load_depth


# ----------------------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------------------


def _numbers(text: str, count: int, what: str, example: str) -> list[float]:
    fields = str(text).replace(",", " ").split()
    if len(fields) != count:
        raise InputError(f"{what} must be {count} numbers like {example!r}, got {text!r}")
    try:
        values = [float(v) for v in fields]
    except ValueError:
        raise InputError(f"{what} must be {count} numbers like {example!r}, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{what} has a non-finite value: {text!r}")
    return values


def parse_pose(text: str) -> np.ndarray:
    """``"qw qx qy qz tx ty tz"`` (cam_from_world, quaternion normalised) → 4x4 pose; `InputError` if malformed."""
    values = _numbers(text, 7, "--pose", "1 0 0 0 0 0 0")
    if math.hypot(*values[:4]) < 1e-12:
        raise InputError(f"--pose has a zero quaternion: {text!r}")
    return pose_from_qt(np.array(values[:4]), np.array(values[4:]))


def parse_intrinsics(text: str, size: str) -> Intrinsics:
    """``"fx fy cx cy"`` and ``"WxH"`` → `Intrinsics` (positive focal lengths and size)."""
    fx, fy, cx, cy = _numbers(text, 4, "--intrinsics", "525 525 320 240")
    parts = str(size).lower().split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise InputError(f"--size must look like 640x480, got {size!r}") from None
    if width < 1 or height < 1:
        raise InputError(f"--size must be positive, got {size!r}")
    if fx <= 0.0 or fy <= 0.0:
        raise InputError(f"--intrinsics: focal lengths must be positive, got fx={fx}, fy={fy}")
    return Intrinsics(fx, fy, cx, cy, width, height)


def find_name(names: Mapping[str, object] | list[str], name: str, what: str) -> str:
    """The key of ``names`` equal to ``name``, or equal after `strip_image_suffix` on both; else `InputError`."""
    keys = list(names)
    if name in keys:
        return name
    wanted = strip_image_suffix(name)
    hits = [k for k in keys if strip_image_suffix(k) == wanted]
    if len(hits) == 1:
        return hits[0]
    if len(hits) > 1:
        raise InputError(f"{what}: {name!r} matches several names: {hits[:5]}")
    examples = ", ".join(sorted(keys)[:5]) or "none"
    raise InputError(f"{what}: no {name!r} among {len(keys)} names (e.g. {examples})")


# ----------------------------------------------------------------------------------------------------------
# Images
# ----------------------------------------------------------------------------------------------------------


def color_to_uint8(color: np.ndarray) -> np.ndarray:
    """Float RGB [H, W, 3] → uint8 (clipped to [0, 1], rounded)."""
    return (np.clip(color, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def occupancy_to_uint8(occupancy: np.ndarray) -> np.ndarray:
    """Occupancy [H, W] in [0, 1] → uint8 ``round(255 O)``."""
    return (np.clip(occupancy, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def expected_depth(depth: np.ndarray, occupancy: np.ndarray, min_occupancy: float = 0.5) -> np.ndarray:
    """``D / O`` (metres) where ``O >= min_occupancy``, else 0 (no depth)."""
    valid = occupancy >= max(min_occupancy, 1e-6)
    return np.where(valid, depth / np.maximum(occupancy, 1e-6), 0.0).astype(np.float32)


def depth_to_uint16_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres [H, W] (0 = none) → uint16 millimetres, rounded, clipped to `DEPTH_MAX_MM`; negatives → 0."""
    mm = np.rint(np.nan_to_num(depth_m, nan=0.0, posinf=0.0) * 1000.0)
    return np.clip(mm, 0, DEPTH_MAX_MM).astype(np.uint16)


def depth_colormap(depth_m: np.ndarray, name: str = DEFAULT_COLORMAP) -> np.ndarray:
    """An 8-bit RGB preview of a depth map: near (2nd percentile) to far (98th) over ``name``; 0 → black."""
    from matplotlib import colormaps

    if name not in colormaps:
        raise InputError(f"unknown colormap {name!r}; e.g. turbo, viridis, magma, inferno, gray")
    valid = depth_m > 0
    rgb = np.zeros((*depth_m.shape, 3), dtype=np.uint8)
    if valid.any():
        near, far = np.percentile(depth_m[valid], [2.0, 98.0])
        t = np.clip((depth_m - near) / max(float(far - near), 1e-9), 0.0, 1.0)
        mapped = color_to_uint8(colormaps[name](t)[:, :, :3])
        rgb[valid] = mapped[valid]
    return rgb


# ----------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter  # keep the module docstring's layout
    parser.add_argument("map_dir", type=Path, metavar="MAP_DIR", help="map directory (or a Gaussian .ply)")
    pose = parser.add_mutually_exclusive_group(required=True)
    pose.add_argument(
        "--pose",
        metavar='"qw qx qy qz tx ty tz"',
        help='cam_from_world as in a pose file (--pose="-0.7 ..." if negative)',
    )
    pose.add_argument("--pose-file", type=Path, metavar="POSES.txt", help="pose file to take --name from")
    pose.add_argument("--view", metavar="NAME", help="render at the pose of this mapping image (map.json)")
    parser.add_argument("--name", help="query name in --pose-file")
    parser.add_argument("--intrinsics", metavar='"fx fy cx cy"', help="pinhole intrinsics (needs --size)")
    parser.add_argument("--size", metavar="WxH", help="image size (needs --intrinsics)")
    parser.add_argument("--output", choices=OUTPUTS, default="color", help="what to write (default: color)")
    parser.add_argument(
        "--colormap",
        nargs="?",
        const=DEFAULT_COLORMAP,
        metavar="NAME",
        help=f"depth: write an 8-bit colour-mapped preview instead of 16-bit mm ({DEFAULT_COLORMAP})",
    )
    parser.add_argument(
        "--downscale", type=float_at_least(1.0), default=1.0, metavar="S", help="render 1/S size (>= 1)"
    )
    parser.add_argument("--background", metavar='"r g b"', help="background colour in [0, 1]")
    parser.add_argument(
        "--min-occupancy",
        type=fraction,
        default=0.5,
        metavar="O",
        help="depth: pixels with occupancy below O get no depth (0.5)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="FILE.png", help="output PNG")


def resolve_camera_and_pose(args: argparse.Namespace) -> tuple[Path, Intrinsics, np.ndarray]:
    """(PLY path, intrinsics before --downscale, cam_from_world) from the arguments; nothing is rendered."""
    map_path = Path(args.map_dir)
    if not map_path.exists():
        raise FileNotFoundError(f"map not found: {map_path}")
    if map_path.is_file():
        ply, info_dir = map_path, None
    else:
        ply, info_dir = map_path / GAUSSIANS, map_path
    if not ply.is_file():
        raise FileNotFoundError(f"{map_path}: not a map directory (no {GAUSSIANS})")
    info: MapInfo | None = None

    def map_info() -> MapInfo:
        nonlocal info
        if info is None:
            if info_dir is None:
                raise InputError(
                    f"{map_path} is a bare PLY file: give --pose/--pose-file and --intrinsics/--size"
                )
            if not (info_dir / MAP_JSON).is_file():
                raise FileNotFoundError(
                    f"{map_path}: no {MAP_JSON}, so no mapping views or cameras; "
                    "give --pose/--pose-file and --intrinsics/--size"
                )
            info = Map.load(info_dir).info
        return info

    if (args.intrinsics is None) != (args.size is None):
        raise InputError("--intrinsics and --size go together")
    if args.name is not None and args.pose_file is None:
        raise InputError("--name is for --pose-file")

    view_intrinsics = None
    if args.pose is not None:
        pose = parse_pose(args.pose)
    elif args.pose_file is not None:
        if args.name is None:
            raise InputError("--pose-file needs --name NAME")
        if not args.pose_file.is_file():
            raise FileNotFoundError(f"pose file not found: {args.pose_file}")
        poses = read_poses(args.pose_file)
        pose = poses[find_name(poses, args.name, str(args.pose_file))]
    else:
        views = {v.name: v for v in map_info().mapping}
        view = views[find_name(views, args.view, f"{map_path} mapping views")]
        pose, view_intrinsics = view.pose(), view.intrinsics
    pose = check_pose(pose, "pose")

    if args.intrinsics is not None:
        intrinsics = parse_intrinsics(args.intrinsics, args.size)
    elif view_intrinsics is not None:
        intrinsics = view_intrinsics
    else:
        mapping = map_info().mapping
        if not mapping:
            raise InputError(f"{map_path}: map.json lists no mapping camera; give --intrinsics and --size")
        intrinsics = mapping[0].intrinsics
    return ply, intrinsics, pose


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--out must be a .png file, got {out}")
    check_distinct(
        {"--out": out},
        inputs={"map": args.map_dir, "--pose-file": args.pose_file},
        input_dirs={"map": args.map_dir},
    )
    check_output_file(out, "--out")
    if args.colormap is not None and args.output != "depth":
        raise InputError("--colormap is for --output depth")
    background = None
    if args.background is not None:
        r, g, b = _numbers(args.background, 3, "--background", "1 1 1")
        background = (r, g, b)

    ply, intrinsics, pose = resolve_camera_and_pose(args)
    if args.downscale != 1.0:
        intrinsics = intrinsics.scaled(1.0 / args.downscale)
    check_memory(
        RENDER_BYTES_PER_PIXEL * intrinsics.width * intrinsics.height
        + MAP_BYTES_PER_FILE_BYTE * ply.stat().st_size,
        f"rendering {ply} at {intrinsics.width}x{intrinsics.height}",
    )
    camera = _core.Camera(
        intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height
    )
    if args.colormap is not None:
        depth_colormap(np.zeros((1, 1), dtype=np.float32), args.colormap)  # check the name before rendering
    gaussians = _core.Gaussians.load(ply)
    result = _core.render(gaussians, camera, pose, background=background)

    if args.output == "color":
        image = color_to_uint8(result.color)
    elif args.output == "occupancy":
        image = occupancy_to_uint8(result.occupancy)
    else:
        depth = expected_depth(result.depth, result.occupancy, args.min_occupancy)
        image = depth_to_uint16_mm(depth) if args.colormap is None else depth_colormap(depth, args.colormap)
    write_png(out, image)
    print(f"wrote {out} ({intrinsics.width}x{intrinsics.height}, {args.output}, {image.dtype})")
    return 0


__all__ = [
    "color_to_uint8",
    "depth_colormap",
    "depth_to_uint16_mm",
    "expected_depth",
    "find_name",
    "occupancy_to_uint8",
    "parse_intrinsics",
    "parse_pose",
    "resolve_camera_and_pose",
]
