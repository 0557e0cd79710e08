"""Geometry, once for the whole package, with the Rust core's rules: rotations and quaternions, SE(3), cameras,
depth between cameras.

Contract:
- A pose is a 4x4 float64 numpy array ``a_from_b`` (rigid within `RIGID_TOLERANCE`, the core's tolerance:
  orthonormal rotation with det +1, bottom row ``0 0 0 1``); the stored pose is ``cam_from_world``. Dataset
  rotations a little off orthonormal are repaired once, when read (`repair_rotation`).
- Quaternions are ``[w, x, y, z]`` (wxyz). `quat_to_rotmat` normalises its input (zero or non-finite input
  raises `InputError`); `rotmat_to_quat` uses Shepperd's largest-diagonal method and returns a unit
  quaternion with ``w >= 0`` (for ``w == 0``, i.e. 180 degree rotations, the first non-zero of x, y, z is
  positive), so every rotation has exactly one quaternion.
- se(3) tangents are 6-vectors ``[rho; phi]``: translation part first, then the rotation vector (axis times
  angle in radians). ``exp_se3`` / ``log_se3`` are exact inverses for rotation angles in ``[0, pi)``.
- ``perturb(cam_from_world, delta) = exp_se3(delta) @ cam_from_world``: the perturbation acts in the camera
  frame (left multiplication), as everywhere in logs.
- Cameras: `scaled_size` is the one rule for the size of a resized image (the core's `Camera::scaled`: round
  half away from zero, at least 1 pixel); `camera_of` turns `Intrinsics` into a core `Camera`.
- Depth between cameras: `warp_depth` forward-warps a depth map into another camera (z-buffered);
  `register_depth` resamples a depth camera's image onto a colour camera sharing its centre.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .errors import DatasetError, InputError

if TYPE_CHECKING:
    from . import _core
    from .datasets.base import Intrinsics

# Largest deviation of R^T R from the identity (and of the bottom row from 0 0 0 1) accepted as a rigid pose:
# the Rust core's rule (`Pose::from_matrix`), so a pose Python accepts is one the core accepts.
RIGID_TOLERANCE = 1e-6
# How far a stored rotation may be from orthonormal and still be repaired (`repair_rotation`): dataset poses
# written with few digits (7-Scenes: up to 4e-4) are, anything further is a wrong matrix.
REPAIRABLE_TOLERANCE = 0.05
SH_C0 = 0.28209479177387814  # degree-0 spherical harmonic: colour = SH_C0 * sh[0] + 0.5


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


def repair_rotation(matrix: np.ndarray, where: str) -> np.ndarray:
    """The nearest rotation of an almost-rotation read from a file; a matrix further than
    `REPAIRABLE_TOLERANCE` from orthonormal, or a reflection, raises DatasetError naming ``where``."""
    r = np.asarray(matrix, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise DatasetError(f"{where}: rotation is not a finite 3x3 matrix: {r.tolist()}")
    deviation = float(np.abs(r.T @ r - np.eye(3)).max())
    if deviation > REPAIRABLE_TOLERANCE:
        raise DatasetError(f"{where}: rotation is not orthonormal (max |R^T R - I| = {deviation:.3g})")
    if np.linalg.det(r) < 0:
        raise DatasetError(f"{where}: rotation is a reflection (determinant < 0)")
    return nearest_rotation(r)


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
            "re-orthonormalise it (geometry.nearest_rotation)"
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
# Cameras and depth
# ----------------------------------------------------------------------------------------------------------


def scaled_size(width: int, height: int, factor: float) -> tuple[int, int]:
    """The size of an image resized by ``factor``: round half away from zero, at least 1 (the core's rule)."""
    if not (math.isfinite(factor) and factor > 0):
        raise InputError(f"scale factor must be positive, got {factor}")
    return max(1, math.floor(width * factor + 0.5)), max(1, math.floor(height * factor + 0.5))


def camera_of(intrinsics: Intrinsics) -> _core.Camera:
    """The core's camera of these intrinsics."""
    from . import _core

    i = intrinsics
    return _core.Camera(i.fx, i.fy, i.cx, i.cy, i.width, i.height)


def warp_depth(
    depth: np.ndarray,
    src: Intrinsics,
    src_from_world: np.ndarray,
    dst: Intrinsics,
    dst_from_world: np.ndarray,
) -> np.ndarray:
    """Forward-warp a depth map into another camera (z-buffered, 0 where nothing lands)."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    x = ((u + 0.5) - src.cx) / src.fx * z
    y = ((v + 0.5) - src.cy) / src.fy * z
    p_src = np.stack([x, y, z, np.ones_like(z)])
    p_dst = dst_from_world @ np.linalg.inv(src_from_world) @ p_src
    zd = p_dst[2]
    front = zd > 1e-3
    ud = np.floor(dst.fx * p_dst[0, front] / zd[front] + dst.cx).astype(np.int64)
    vd = np.floor(dst.fy * p_dst[1, front] / zd[front] + dst.cy).astype(np.int64)
    zd = zd[front]
    inside = (ud >= 0) & (ud < dst.width) & (vd >= 0) & (vd < dst.height)
    out = np.full(dst.height * dst.width, np.inf)
    np.minimum.at(out, vd[inside] * dst.width + ud[inside], zd[inside])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(dst.height, dst.width).astype(np.float32)


def register_depth(
    depth: np.ndarray, depth_intrinsics: Intrinsics, color_intrinsics: Intrinsics
) -> np.ndarray:
    """Depth seen by a pinhole depth camera resampled onto the colour camera's pixel grid.

    The two cameras are taken to share optical centre and axes (only their intrinsics differ), so a point's z
    is the same in both and each colour pixel's ray meets the depth image at exactly one place: a nearest
    neighbour lookup there is exact, with no z-buffer needed. Colour pixels whose ray leaves the depth image get
    0 (no depth). Pixel centres are at +0.5 in both intrinsics.
    """
    d, c = depth_intrinsics, color_intrinsics
    if depth.shape != (d.height, d.width):
        raise DatasetError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but its intrinsics say {d.width}x{d.height}"
        )
    u = (np.arange(c.width, dtype=np.float64) + 0.5 - c.cx) / c.fx * d.fx + d.cx - 0.5
    v = (np.arange(c.height, dtype=np.float64) + 0.5 - c.cy) / c.fy * d.fy + d.cy - 0.5
    map_x = np.broadcast_to(u[None, :], (c.height, c.width)).astype(np.float32)
    map_y = np.broadcast_to(v[:, None], (c.height, c.width)).astype(np.float32)
    out = cv2.remap(depth, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return np.ascontiguousarray(out, dtype=np.float32)
