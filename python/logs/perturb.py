"""The pose-recovery protocol's perturbation sampler (LLFF / Mip-NeRF 360: start from a perturbed true pose).

Contract:
- `sample_perturbations` returns ``[n, 6]`` float64 se(3) tangents ``delta = [rho; phi]`` (translation first),
  to be applied as ``perturb(cam_from_world, delta) = exp_se3(delta) @ cam_from_world`` (logs.geometry).
- Each tangent has a rotation axis uniform on the sphere and an angle uniform in ``r_range_deg``, and a
  translation direction uniform on the sphere and a magnitude uniform in ``t_range``. The magnitude is that of
  the translation part of ``exp_se3(delta)`` (``rho = V(phi)^-1 * magnitude * direction``, V the SO(3) left
  Jacobian), not of ``rho`` itself, so that for every pose T
  ``evaluate.pose_errors(perturb(T, delta), T) == (magnitude, angle)`` exactly (up to rounding): the camera
  centre moves by exactly the magnitude and the camera rotates by exactly the angle.
- Ranges are in NeRF units and degrees. ``translation_scale`` multiplies the magnitudes (pass
  ``1 / nerf_scale`` to get world units). To rescale tangents afterwards, multiply ``delta[:, :3]`` only,
  never the whole row (that would change the angles too); the translation error scales exactly with it.
- The same ``seed`` gives the same tangents (numpy ``default_rng``), and the first k of n samples are the k
  samples drawn with n = k.
- Presets: ``"small"`` (delta_s: 0-0.1 units, 0-20 degrees) and ``"medium"`` (delta_m: 0.1-0.2 units,
  20-40 degrees), as in METHOD.md section 4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .geometry import perturb, so3_left_jacobian_inv


@dataclass(frozen=True)
class PerturbationPreset:
    """Ranges of a named perturbation level: translation in NeRF units, rotation in degrees."""

    t_range: tuple[float, float]
    r_range_deg: tuple[float, float]


PRESETS: dict[str, PerturbationPreset] = {
    "small": PerturbationPreset(t_range=(0.0, 0.1), r_range_deg=(0.0, 20.0)),
    "medium": PerturbationPreset(t_range=(0.1, 0.2), r_range_deg=(20.0, 40.0)),
}


def tangent_from_motion(translation: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """The tangent ``[rho; phi]`` whose ``exp_se3`` is ``[exp_so3(rotvec), translation]`` exactly."""
    translation = np.asarray(translation, dtype=np.float64)
    rotvec = np.asarray(rotvec, dtype=np.float64)
    if translation.shape != (3,) or rotvec.shape != (3,):
        raise InputError(f"expected two 3-vectors, got shapes {translation.shape} and {rotvec.shape}")
    return np.concatenate([so3_left_jacobian_inv(rotvec) @ translation, rotvec])


def sample_perturbations(
    n: int,
    t_range: tuple[float, float] = (0.0, 0.1),
    r_range_deg: tuple[float, float] = (0.0, 20.0),
    seed: int = 0,
    *,
    translation_scale: float = 1.0,
) -> np.ndarray:
    """``[n, 6]`` tangents with exact translation magnitudes in ``t_range`` and angles in ``r_range_deg``.

    See the module docstring for the distribution and for how to apply and rescale the tangents.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise InputError(f"n must be a non-negative integer, got {n!r}")
    t_lo, t_hi = _check_range(t_range, "t_range", upper=math.inf)
    r_lo, r_hi = _check_range(r_range_deg, "r_range_deg", upper=180.0)
    if not math.isfinite(translation_scale) or translation_scale <= 0.0:
        raise InputError(f"translation_scale must be a positive finite number, got {translation_scale}")
    # One row of 6 uniforms per sample, so the first k samples do not depend on n.
    u = np.random.default_rng(seed).random((n, 6))
    axes = _sphere_points(u[:, 0], u[:, 1])
    angles = np.radians(r_lo + (r_hi - r_lo) * u[:, 2])
    directions = _sphere_points(u[:, 3], u[:, 4])
    magnitudes = (t_lo + (t_hi - t_lo) * u[:, 5]) * translation_scale
    deltas = np.empty((n, 6), dtype=np.float64)
    for i in range(n):
        deltas[i] = tangent_from_motion(directions[i] * magnitudes[i], axes[i] * angles[i])
    return deltas


def sample_preset(preset: str, n: int, seed: int = 0, *, translation_scale: float = 1.0) -> np.ndarray:
    """`sample_perturbations` with the ranges of a named preset ("small" or "medium")."""
    if preset not in PRESETS:
        raise InputError(f"unknown perturbation preset {preset!r}; choose one of {sorted(PRESETS)}")
    p = PRESETS[preset]
    return sample_perturbations(n, p.t_range, p.r_range_deg, seed, translation_scale=translation_scale)


def apply_perturbation(cam_from_world: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``exp_se3(delta) @ cam_from_world`` (the same as `logs.geometry.perturb`)."""
    return perturb(cam_from_world, delta)


def _check_range(value: tuple[float, float], what: str, upper: float) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a pair (low, high), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= upper):
        raise InputError(f"{what} must satisfy 0 <= low <= high <= {upper:g}, got {value!r}")
    return lo, hi


def _sphere_points(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``[n, 3]`` unit vectors from uniforms in [0, 1): ``z = 2u - 1``, azimuth ``2 pi v`` (uniform on the sphere)."""
    z = 2.0 * u - 1.0
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    azimuth = 2.0 * math.pi * v
    return np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], axis=1)
