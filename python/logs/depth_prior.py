"""Depth priors for mapping views without sensor depth, from geometry only (no network weights can be
installed here; METHOD.md §1.3): multi-view stereo on the mapping views with their known poses, and the depth
of the triangulated SfM points.

Contract:
- `mvs_priors(views, model, config)`: one (depth [H, W] metres, confidence [H, W] in [0, 1]) per view, by the
  core's plane sweep (`_core.mvs_depth_all`: NCC over fronto-parallel planes against the view's neighbours,
  sub-plane refinement, then a multi-view consistency filter). Neighbours: the `MvsConfig.neighbours` mapping
  views nearest by camera centre among those looking within `MvsConfig.max_angle_deg` of the view's direction
  (the nearest by angle when none does). Depth bounds: per view, from the SfM points it observes (2nd and 98th
  percentile of their depth, widened by `MvsConfig.margin`), else from every point in front of it.
- `sparse_priors(views, model)`: per view, the depth of the SfM points it observes at their keypoints' pixels
  (0 elsewhere) — metric where it is set, but a few hundred pixels on a few-shot map.
- `split_prior(depth, confidence, threshold)`: the metric part (depth where the confidence reaches
  ``threshold``, for the depth L1) and the prior (every depth, for the Pearson loss, which only trusts its shape).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from logs import _core
from logs.datasets.base import Intrinsics
from logs.errors import InputError
from logs.executor import Executor
from logs.geometry import camera_center, camera_of

if TYPE_CHECKING:
    from logs.mapping import LoadedView
    from logs.sfm import SparseModel


@dataclass(frozen=True)
class MvsConfig:
    """Plane-sweep settings; None leaves the core's default (`_core.mvs_depth_all`)."""

    neighbours: int = 3  # source views per reference view
    max_angle_deg: float = 60.0  # neighbours look within this angle of the view's direction
    margin: float = 1.25  # depth bounds widened by this factor (near / m, far * m)
    num_planes: int | None = None
    window: int | None = None
    min_ncc: float | None = None
    confidence: float = 0.5  # `split_prior` threshold: depth the L1 loss trusts as metric


def neighbours_of(poses: Sequence[np.ndarray], k: int, max_angle_deg: float) -> list[list[int]]:
    """For each pose, the ``k`` others nearest by camera centre among those looking within ``max_angle_deg``
    (then the next nearest by viewing angle, when too few do)."""
    centres = np.array([camera_center(p) for p in poses])
    axes = np.array([np.asarray(p)[2, :3] for p in poses])
    cos_max = np.cos(np.radians(max_angle_deg))
    out = []
    for i in range(len(poses)):
        others = [j for j in range(len(poses)) if j != i]
        close = sorted(
            (j for j in others if axes[i] @ axes[j] >= cos_max),
            key=lambda j: np.linalg.norm(centres[j] - centres[i]),
        )
        rest = sorted((j for j in others if j not in close), key=lambda j: -float(axes[i] @ axes[j]))
        out.append((close + rest)[:k])
    return out


def depth_bounds(
    model: SparseModel, view_index: int, cam_from_world: np.ndarray, margin: float
) -> tuple[float, float]:
    """(near, far) of a view from the depths of the SfM points it observes (else all points in front)."""
    pose = np.asarray(cam_from_world)
    seen = model.track_point[model.track_image == view_index]
    points = model.points[np.unique(seen)] if len(seen) >= 8 else model.points
    z = (points @ pose[:3, :3].T + pose[:3, 3])[:, 2]
    z = z[z > 1e-6]
    if len(z) < 2:
        raise InputError(f"mapping view {view_index}: no SfM point in front of it to bound its depth")
    near, far = np.percentile(z, [2.0, 98.0])
    return float(near / margin), float(far * margin)


def mvs_priors(
    views: Sequence[LoadedView],
    model: SparseModel,
    config: MvsConfig | None = None,
    executor: Executor | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(depth, confidence) of every mapping view by multi-view stereo (see the module docstring). With an
    ``executor`` (`logs.executor`, e.g. Ray tasks) each view's plane sweep is one item of it (`sweep_view`)
    and the consistency filter runs here after them: the same numbers as the all-views call."""
    config = config or MvsConfig()
    if len(views) < 2:
        raise InputError("multi-view stereo needs at least 2 mapping views")
    poses = [np.asarray(v.frame.cam_from_world, dtype=np.float64) for v in views]
    bounds = [depth_bounds(model, i, p, config.margin) for i, p in enumerate(poses)]
    weights = np.array([0.299, 0.587, 0.114], np.float32)
    greys = [np.ascontiguousarray(v.color @ weights, dtype=np.float32) for v in views]
    options = {
        k: getattr(config, k) for k in ("num_planes", "window", "min_ncc") if getattr(config, k) is not None
    }
    neighbours = neighbours_of(poses, min(config.neighbours, len(views) - 1), config.max_angle_deg)
    if executor is not None:
        jobs = [
            SweepJob(
                greys[i],
                views[i].intrinsics,
                poses[i],
                [greys[j] for j in near],
                [views[j].intrinsics for j in near],
                [poses[j] for j in near],
                bounds[i],
                options,
            )
            for i, near in enumerate(neighbours)
        ]
        swept = executor(sweep_view, jobs, desc="mvs")
        return _core.mvs_filter(
            [depth for depth, _ in swept],
            [confidence for _, confidence in swept],
            [camera_of(v.intrinsics) for v in views],
            poses,
            neighbours,
        )
    return _core.mvs_depth_all(
        greys,
        [camera_of(v.intrinsics) for v in views],
        poses,
        neighbours,
        depth_min=[b[0] for b in bounds],
        depth_max=[b[1] for b in bounds],
        **options,
    )


@dataclass(frozen=True)
class SweepJob:
    """One view's plane sweep against its neighbours: what `sweep_view` needs, picklable (no core objects)."""

    grey: np.ndarray  # [H, W] float32
    intrinsics: Intrinsics
    cam_from_world: np.ndarray  # [4, 4]
    source_greys: list[np.ndarray]
    source_intrinsics: list[Intrinsics]
    source_poses: list[np.ndarray]
    bounds: tuple[float, float]  # (depth_min, depth_max)
    options: dict  # num_planes, window, min_ncc when set


def sweep_view(job: SweepJob) -> tuple[np.ndarray, np.ndarray]:
    """(depth [H, W], confidence [H, W]) of one view by the core's plane sweep, before the consistency filter."""
    return _core.mvs_depth(
        job.grey,
        camera_of(job.intrinsics),
        job.cam_from_world,
        job.source_greys,
        [camera_of(k) for k in job.source_intrinsics],
        job.source_poses,
        depth_min=job.bounds[0],
        depth_max=job.bounds[1],
        **job.options,
    )


def sparse_priors(
    views: Sequence[LoadedView], model: SparseModel, keypoints: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """Per view, the depth of the SfM points it observes at the pixels of their keypoints (0 elsewhere);
    ``keypoints[i]``: view i's keypoints [N, 2] at full resolution, scaled to the view's size here."""
    out = []
    for i, view in enumerate(views):
        k = view.intrinsics
        depth = np.zeros((k.height, k.width), np.float32)
        rows = np.flatnonzero(model.track_image == i)
        if len(rows):
            pose = np.asarray(view.frame.cam_from_world)
            xyz = model.points[model.track_point[rows]]
            z = (xyz @ pose[:3, :3].T + pose[:3, 3])[:, 2]
            full = view.frame.intrinsics
            kp = np.asarray(keypoints[i])[model.track_keypoint[rows]]
            u = np.floor(kp[:, 0] * k.width / full.width).astype(int)
            v = np.floor(kp[:, 1] * k.height / full.height).astype(int)
            ok = (z > 0) & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
            depth[v[ok], u[ok]] = z[ok]
        out.append(depth)
    return out


def split_prior(depth: np.ndarray, confidence: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(metric depth where ``confidence >= threshold`` else 0, every depth as the prior)."""
    metric = np.where(confidence >= threshold, depth, 0.0).astype(np.float32)
    return metric, np.ascontiguousarray(depth, dtype=np.float32)
