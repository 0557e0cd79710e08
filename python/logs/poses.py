"""Rotations, SE(3) helpers and pose files.

Contract:
- A pose is a 4x4 float64 numpy array ``a_from_b`` (rigid: orthonormal rotation with det +1, bottom row
  ``0 0 0 1``); the stored pose is ``cam_from_world``.
- Quaternions are ``[w, x, y, z]`` (wxyz). `quat_to_rotmat` normalises its input (zero or non-finite input
  raises `InputError`); `rotmat_to_quat` uses Shepperd's largest-diagonal method and returns a unit
  quaternion with ``w >= 0`` (for ``w == 0``, i.e. 180 degree rotations, the first non-zero of x, y, z is
  positive), so every rotation has exactly one quaternion.
- se(3) tangents are 6-vectors ``[rho; phi]``: translation part first, then the rotation vector (axis times
  angle in radians). ``exp_se3`` / ``log_se3`` are exact inverses for rotation angles in ``[0, pi)``.
- ``perturb(cam_from_world, delta) = exp_se3(delta) @ cam_from_world``: the perturbation acts in the camera
  frame (left multiplication), as everywhere in logs.
- Pose files have one line per query, ``name qw qx qy qz tx ty tz`` (cam_from_world, the hloc /
  visual-localization-benchmark format), sorted by name, floats written with full (round-trip) precision.
  `write_poses` writes atomically (`logs.fileio`). `read_poses` ignores
  blank lines and lines starting with ``#``; a malformed line, a duplicate name, a non-finite value or a zero
  quaternion raises `InputError` naming the file and line; non-unit quaternions are normalised.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import read_text, write_text

# Largest deviation of R^T R from the identity (and of the bottom row from 0 0 0 1) accepted as a rigid pose.
RIGID_TOLERANCE = 1e-5


# ----------------------------------------------------------------------------------------------------------
# Rotations and quaternions
# ----------------------------------------------------------------------------------------------------------


def quat_to_rotmat(qvec: np.ndarray) -> np.ndarray:
    """The 3x3 rotation matrix of the quaternion ``qvec = [w, x, y, z]`` (normalised first)."""
    q = np.asarray(qvec, dtype=np.float64)
    if q.shape != (4,):
        raise InputError(f"quaternion must have shape (4,), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"quaternion has non-finite values: {q}")
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        raise InputError(f"quaternion has (near) zero norm: {q}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_quat(rotmat: np.ndarray) -> np.ndarray:
    """The unit quaternion ``[w, x, y, z]`` (``w >= 0``) of a 3x3 rotation matrix (Shepperd's method).

    The branch is chosen by the largest of (trace, R00, R11, R22), so the divisor ``s`` is at least 2 for any
    3x3 matrix; a slightly non-orthonormal input gives the quaternion of a nearby rotation (this function does
    not check orthonormality: `check_pose` does).
    """
    r = np.asarray(rotmat, dtype=np.float64)
    if r.shape != (3, 3):
        raise InputError(f"rotation matrix must have shape (3, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise InputError("rotation matrix has non-finite values")
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    candidates = (trace, r[0, 0], r[1, 1], r[2, 2])
    branch = int(np.argmax(candidates))
    if branch == 0:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))  # s = 4w
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif branch == 1:
        s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))  # s = 4x
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif branch == 2:
        s = 2.0 * math.sqrt(max(1.0 - r[0, 0] + r[1, 1] - r[2, 2], 0.0))  # s = 4y
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 - r[0, 0] - r[1, 1] + r[2, 2], 0.0))  # s = 4z
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    quat = np.array(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return canonical_quat(quat)


def canonical_quat(qvec: np.ndarray) -> np.ndarray:
    """``q`` or ``-q`` (same rotation): the one with ``w > 0``, or for ``w == 0`` first non-zero of x, y, z > 0."""
    q = np.asarray(qvec, dtype=np.float64).copy()
    if q[0] < 0.0:
        return -q
    if q[0] == 0.0:
        q[0] = 0.0  # no "-0.0" in files
        for value in q[1:]:
            if value != 0.0:
                return -q if value < 0.0 else q
    return q


def nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest (Frobenius) to a 3x3 matrix, by SVD; for re-orthonormalising dataset poses."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise InputError(f"expected a finite 3x3 matrix, got shape {m.shape}")
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    if d == 0.0:
        raise InputError("matrix is singular; no nearest rotation")
    return u @ np.diag([1.0, 1.0, d]) @ vt


def skew(v: np.ndarray) -> np.ndarray:
    """The 3x3 cross-product matrix ``[v]_x`` (``skew(a) @ b == cross(a, b)``)."""
    x, y, z = np.asarray(v, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """The rotation matrix of the rotation vector ``phi`` (axis times angle in radians), Rodrigues' formula."""
    phi = _vector(phi, 3, "rotation vector")
    theta = float(np.linalg.norm(phi))
    k = skew(phi)
    if theta < 1e-4:
        a = 1.0 - theta**2 / 6.0  # sin(theta) / theta
        b = 0.5 - theta**2 / 24.0  # (1 - cos(theta)) / theta^2
    else:
        a = math.sin(theta) / theta
        b = 2.0 * math.sin(0.5 * theta) ** 2 / theta**2
    return np.eye(3) + a * k + b * (k @ k)


def log_so3(rotmat: np.ndarray) -> np.ndarray:
    """The rotation vector (angle in ``[0, pi]``) of a rotation matrix, via its quaternion (robust at 0 and pi)."""
    q = rotmat_to_quat(rotmat)
    w, v = q[0], q[1:]
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        return 2.0 * v / w  # angle / sin(angle / 2) -> 2 / w as the angle -> 0
    return v * (2.0 * math.atan2(n, w) / n)


def rotation_angle(rotmat: np.ndarray) -> float:
    """The rotation angle in radians, in ``[0, pi]``: ``2 atan2(|q_xyz|, |q_w|)``, accurate at 0 and at pi."""
    q = rotmat_to_quat(rotmat)
    return 2.0 * math.atan2(float(np.linalg.norm(q[1:])), abs(float(q[0])))


# ----------------------------------------------------------------------------------------------------------
# SE(3)
# ----------------------------------------------------------------------------------------------------------


def check_pose(pose: np.ndarray, what: str = "pose") -> np.ndarray:
    """``pose`` as a float64 4x4 array after checking it is finite and rigid; raises `InputError` otherwise."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(f"{what}: expected a 4x4 matrix, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what}: has non-finite values")
    if np.max(np.abs(p[3] - [0.0, 0.0, 0.0, 1.0])) > RIGID_TOLERANCE:
        raise InputError(f"{what}: bottom row is {p[3]}, expected [0, 0, 0, 1]")
    r = p[:3, :3]
    deviation = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if deviation > RIGID_TOLERANCE or np.linalg.det(r) <= 0.0:
        raise InputError(
            f"{what}: rotation is not orthonormal with det +1 (max |R^T R - I| = {deviation:.3g}); "
            "re-orthonormalise it (poses.nearest_rotation)"
        )
    return p


def make_pose(rotmat: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """The 4x4 pose ``[R t; 0 1]``."""
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(rotmat, dtype=np.float64)
    pose[:3, 3] = _vector(tvec, 3, "translation")
    return pose


def pose_from_qt(qvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """The 4x4 pose of a quaternion ``[w, x, y, z]`` (normalised) and a translation."""
    return make_pose(quat_to_rotmat(qvec), tvec)


def pose_to_qt(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The canonical quaternion ``[w, x, y, z]`` (``w >= 0``) and the translation of a 4x4 pose."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(f"expected a 4x4 pose, got shape {p.shape}")
    return rotmat_to_quat(p[:3, :3]), p[:3, 3].copy()


def invert(pose: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4x4 pose: ``[R^T, -R^T t]`` (``b_from_a`` from ``a_from_b``)."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(f"expected a 4x4 pose, got shape {p.shape}")
    r_t = p[:3, :3].T
    return make_pose(r_t, -r_t @ p[:3, 3])


def camera_center(cam_from_world: np.ndarray) -> np.ndarray:
    """The camera centre in world coordinates, ``-R^T t``."""
    p = np.asarray(cam_from_world, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(f"expected a 4x4 pose, got shape {p.shape}")
    return -p[:3, :3].T @ p[:3, 3]


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """The left Jacobian ``V`` of SO(3): ``exp_se3([rho; phi])`` has translation ``V(phi) @ rho``."""
    phi = _vector(phi, 3, "rotation vector")
    theta = float(np.linalg.norm(phi))
    k = skew(phi)
    if theta < 1e-3:
        b = 0.5 - theta**2 / 24.0  # (1 - cos) / theta^2
        c = 1.0 / 6.0 - theta**2 / 120.0  # (theta - sin) / theta^3
    else:
        b = 2.0 * math.sin(0.5 * theta) ** 2 / theta**2
        c = (theta - math.sin(theta)) / theta**3
    return np.eye(3) + b * k + c * (k @ k)


def so3_left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """The inverse of `so3_left_jacobian` (defined for angles below 2 pi)."""
    phi = _vector(phi, 3, "rotation vector")
    theta = float(np.linalg.norm(phi))
    k = skew(phi)
    if theta < 1e-2:
        d = 1.0 / 12.0 + theta**2 / 720.0 + theta**4 / 30240.0
    else:
        d = 1.0 / theta**2 - math.cos(0.5 * theta) / (2.0 * theta * math.sin(0.5 * theta))
    return np.eye(3) - 0.5 * k + d * (k @ k)


def exp_se3(delta: np.ndarray) -> np.ndarray:
    """The 4x4 pose ``Exp([rho; phi]) = [exp_so3(phi), V(phi) rho; 0 1]`` (translation part first)."""
    delta = _vector(delta, 6, "se(3) tangent")
    rho, phi = delta[:3], delta[3:]
    return make_pose(exp_so3(phi), so3_left_jacobian(phi) @ rho)


def log_se3(pose: np.ndarray) -> np.ndarray:
    """The tangent ``[rho; phi]`` of a rigid 4x4 pose (rotation angle in ``[0, pi]``); inverse of `exp_se3`."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(f"expected a 4x4 pose, got shape {p.shape}")
    phi = log_so3(p[:3, :3])
    rho = so3_left_jacobian_inv(phi) @ p[:3, 3]
    return np.concatenate([rho, phi])


def perturb(cam_from_world: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``exp_se3(delta) @ cam_from_world``: the pose perturbed by ``delta = [rho; phi]`` in the camera frame."""
    p = np.asarray(cam_from_world, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(f"expected a 4x4 pose, got shape {p.shape}")
    return exp_se3(delta) @ p


def _vector(value: np.ndarray, size: int, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (size,):
        raise InputError(f"{what} must have shape ({size},), got {v.shape}")
    return v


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
