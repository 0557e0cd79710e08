"""How much to trust a localized pose: the evidence the pipeline has for each query, cheap checks added to it,
and one calibrated confidence in [0, 1] from them.

Evidence (`Evidence`, all computed from the query, the map and the pipeline's own results, never from ground
truth):
- PnP: inliers, inlier ratio (inliers / 2D-3D correspondences), spread (the fraction of a 4×4 grid of the image
  holding an inlier: a pose held by one corner is weak);
- agreement: how far refinement moved the PnP pose, and how far the second opinion of the coarse stage (PnP
  from the ranked images without the winner's leading one, `CoarseResult.second_opinion`) lies from the final
  pose (infinite when there is none: the second opinion is off by default, its weight in the model is 0);
- photometric fit at the final pose (map frame): zero-mean normalised cross-correlation of the query's and the
  render's grey gradients where the map is opaque (`photometric_fit`: edges line up only near the right pose),
  and the opaque fraction of the image;
- refinement: accepted or not, the Gauss-Newton translation standard deviation (from its covariance).

The confidence (`confidence`) is a logistic model of "the pose is within 5 cm and 5° of the truth" on
`features` of the evidence, with the coefficients `WEIGHTS` / `BIAS` fitted by `scripts/fit_confidence.py`
(how, on which queries, and how well it holds on the queries kept out: docs/benchmarks.md). A pose whose
confidence is below the threshold (`DEFAULT_MIN_CONFIDENCE`, `logs localize --min-confidence`) is reported
`uncertain`: in the diagnostics with its pose, not in the pose file unless `--keep-uncertain`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from logs import _core
from logs.evaluate import pose_errors

GRID = 4  # spread: cells per image side


@dataclass(frozen=True)
class Evidence:
    inliers: int
    inlier_ratio: float
    spread: float  # fraction of GRID x GRID cells with an inlier
    refine_shift_m: float  # PnP -> final pose (map units)
    refine_shift_deg: float
    second_shift_m: float  # second opinion -> final pose; inf when there is no second opinion
    second_shift_deg: float
    gradient_ncc: float  # query vs render at the final pose, on opaque pixels; nan when too few
    coverage: float  # opaque fraction of the render at the final pose
    accepted: bool  # refinement lowered the cost (always True without refinement)
    sigma_t_m: float  # Gauss-Newton translation std (sqrt of the trace / 3); nan without a covariance

    def to_dict(self) -> dict:
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()
        }


def inlier_spread(keypoints: np.ndarray, width: int, height: int, grid: int = GRID) -> float:
    """The fraction of a ``grid`` x ``grid`` partition of the image that holds at least one keypoint."""
    points = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0:
        return 0.0
    col = np.clip((points[:, 0] / width * grid).astype(int), 0, grid - 1)
    row = np.clip((points[:, 1] / height * grid).astype(int), 0, grid - 1)
    return len(set(zip(row.tolist(), col.tolist(), strict=True))) / grid**2


def _gradients(grey: np.ndarray) -> np.ndarray:
    gx = cv2.Scharr(grey, cv2.CV_32F, 1, 0)
    gy = cv2.Scharr(grey, cv2.CV_32F, 0, 1)
    return np.hypot(gx, gy)


def photometric_fit(
    gaussians: _core.Gaussians,
    camera: _core.Camera,
    query_color: np.ndarray,
    cam_from_world: np.ndarray,
    min_pixels: int = 200,
) -> tuple[float, float]:
    """(gradient NCC, coverage) of the query [H, W, 3] and the map rendered at ``cam_from_world``."""
    render = _core.render(gaussians, camera, np.asarray(cam_from_world, dtype=np.float64))
    opaque = render.occupancy > 0.5
    coverage = float(opaque.mean())
    if int(opaque.sum()) < min_pixels:
        return float("nan"), coverage
    weights = np.array([0.299, 0.587, 0.114], np.float32)
    q = _gradients(np.ascontiguousarray(query_color @ weights, dtype=np.float32))[opaque]
    r = _gradients(np.ascontiguousarray(np.clip(render.color, 0, 1) @ weights, dtype=np.float32))[opaque]
    q, r = q - q.mean(), r - r.mean()
    denominator = float(np.sqrt((q * q).sum() * (r * r).sum()))
    return (float((q * r).sum()) / denominator if denominator > 0 else float("nan")), coverage


def gather_evidence(
    coarse: object,
    final_pose: np.ndarray,
    refinement: dict | None,
    fit: tuple[float, float],
    width: int,
    height: int,
) -> Evidence:
    """`Evidence` of one localized query from its `CoarseResult`, final pose (map frame), refinement result and
    `photometric_fit`; ``width``, ``height``: the query image's size (the coarse stage's pixels)."""
    pnp = np.asarray(coarse.cam_from_world)
    refine_t, refine_r = pose_errors(final_pose, pnp)
    if coarse.second_opinion is not None:
        second_t, second_r = pose_errors(final_pose, coarse.second_opinion)
    else:
        second_t = second_r = math.inf
    sigma = math.nan
    accepted = True
    if refinement is not None:
        accepted = bool(refinement.get("accepted", True))
        covariance = refinement.get("covariance")
        if covariance is not None:
            sigma = math.sqrt(max(float(np.trace(np.asarray(covariance)[:3, :3])), 0.0) / 3.0)
    return Evidence(
        inliers=int(coarse.num_inliers),
        inlier_ratio=coarse.num_inliers / max(coarse.num_correspondences, 1),
        spread=inlier_spread(coarse.inlier_keypoints, width, height),
        refine_shift_m=refine_t,
        refine_shift_deg=refine_r,
        second_shift_m=second_t,
        second_shift_deg=second_r,
        gradient_ncc=fit[0],
        coverage=fit[1],
        accepted=accepted,
        sigma_t_m=sigma,
    )


# ----------------------------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------------------------

FEATURE_NAMES = (
    "log_inliers",
    "inlier_ratio",
    "spread",
    "log_refine_shift_cm",
    "log_second_shift_cm",
    "gradient_ncc",
    "coverage",
)
_SHIFT_CAP_CM = 100.0  # shifts (and a missing second opinion) count as at most this far


def _log_cm(metres: float) -> float:
    cm = 100.0 * metres if math.isfinite(metres) else _SHIFT_CAP_CM
    return math.log10(1.0 + min(cm, _SHIFT_CAP_CM))


def features(e: Evidence) -> list[float]:
    """The model's inputs, in `FEATURE_NAMES` order (missing values neutral: NCC 0, coverage 0)."""
    return [
        math.log(max(e.inliers, 1)),
        e.inlier_ratio,
        e.spread,
        _log_cm(e.refine_shift_m),
        _log_cm(e.second_shift_m),
        e.gradient_ncc if math.isfinite(e.gradient_ncc) else 0.0,
        e.coverage if math.isfinite(e.coverage) else 0.0,
    ]


# Fitted by scripts/fit_confidence.py (docs/benchmarks.md, "Confidence") on the redkitchen 10-frame map: the
# validation-half queries (frames 10 mod 40), the unmapped frames that are not queries, and each of them
# mirrored (130 posed queries, 65 of them off by more than 25 cm or 5 degrees); the report half (frames 30 mod
# 40, and their mirrored images) took no part. L2 = 1 on standardised features. FEATURE_NAMES order. The second opinion is left out
# (--drop log_second_shift_cm): fitted, its weight came out positive (a farther second opinion raising the
# confidence) and the flag's precision / recall were the same without it.
WEIGHTS = (0.0328, 4.4382, 1.1354, -2.6251, 0.0, 4.1227, 1.582)
BIAS = -4.9251
# Below this confidence a pose is `uncertain`: on the fitting queries no pose off by more than 25 cm or 5° is
# above it, and 55 of the 56 within 5 cm and 5° are.
DEFAULT_MIN_CONFIDENCE = 0.5


def confidence(e: Evidence) -> float:
    """The calibrated probability that the pose with this evidence is within 5 cm and 5° of the truth."""
    z = BIAS + sum(w * x for w, x in zip(WEIGHTS, features(e), strict=True))
    return 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0
