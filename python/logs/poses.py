"""Pose files: one line per query, ``name qw qx qy qz tx ty tz`` (cam_from_world, the hloc /
visual-localization-benchmark format).

Contract: `write_poses` writes the lines sorted by name, floats with full (round-trip) precision, atomically
(`logs.fileio`); every pose is checked (4x4, finite, rigid: `logs.geometry.check_pose`) and every name before
anything is written. `read_poses` ignores blank lines and lines starting with ``#``; a malformed line, a
duplicate name, a non-finite value or a zero quaternion raises `InputError` naming the file and line; non-unit
quaternions are normalised.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import read_text, write_text
from .geometry import check_pose, pose_from_qt, pose_to_qt

# ----------------------------------------------------------------------------------------------------------
# Pose files
# ----------------------------------------------------------------------------------------------------------


def check_pose_name(name: str) -> str:
    """``name`` if it can be a pose-file name (a non-empty str, no whitespace, not starting with ``#``)."""
    if not isinstance(name, str) or not name:
        raise InputError(f"pose name must be a non-empty string, got {name!r}")
    if any(c.isspace() for c in name):
        raise InputError(f"pose name {name!r} contains whitespace; pose files cannot store it")
    if name.startswith("#"):
        raise InputError(f"pose name {name!r} starts with '#', which pose files read as a comment")
    return name


def format_pose_line(name: str, cam_from_world: np.ndarray) -> str:
    """One pose-file line ``name qw qx qy qz tx ty tz`` (no newline), floats in round-trip precision."""
    check_pose_name(name)
    pose = check_pose(cam_from_world, f"pose {name!r}")
    qvec, tvec = pose_to_qt(pose)
    return " ".join([name, *(repr(float(v)) for v in (*qvec, *tvec))])


def write_poses(path: str | os.PathLike[str], poses: Mapping[str, np.ndarray]) -> None:
    """Write ``{name: cam_from_world}`` to a pose file, sorted by name, atomically.

    Every pose is checked (4x4, finite, rigid) and every name (no whitespace, not starting with ``#``) before
    anything is written; a bad one raises `InputError` and leaves ``path`` untouched.
    """
    lines = [format_pose_line(name, poses[name]) for name in sorted(poses)]
    write_text(path, "".join(line + "\n" for line in lines))


def read_poses(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a pose file into ``{name: cam_from_world}`` (4x4 float64); see the module docstring for the rules."""
    path = Path(path)
    text = read_text(path, "pose file")
    poses: dict[str, np.ndarray] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{path}:{number}"
        fields = line.split()
        if len(fields) != 8:
            raise InputError(f"{where}: expected 'name qw qx qy qz tx ty tz' (8 fields), got {len(fields)}")
        name = fields[0]
        try:
            values = np.array([float(v) for v in fields[1:]], dtype=np.float64)
        except ValueError as exc:
            raise InputError(f"{where}: cannot parse a number ({exc})") from None
        if not np.all(np.isfinite(values)):
            raise InputError(f"{where}: non-finite value in {line!r}")
        if float(np.linalg.norm(values[:4])) < 1e-12:
            raise InputError(f"{where}: zero quaternion for {name!r}")
        if name in poses:
            raise InputError(f"{where}: duplicate name {name!r}")
        poses[name] = pose_from_qt(values[:4], values[4:])
    return poses
