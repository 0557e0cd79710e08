"""Frame alignment: a pose refined against the map, expressed in the frame of the mapping poses around it.

A map trained on posed images is a compromise between its views. When the given poses are not exactly
consistent with each other (any SLAM or KinectFusion trajectory: on 7-Scenes redkitchen, 50 views), the map
renders mapping view `i` best not at its given pose `T_i` but at a nearby pose `T̂_i` (its *map-optimal*
pose; 0.9 cm / 0.36° away there). Even exact poses leave the map's own bias (the demo's room: 0.7 cm).
Photometric refinement finds a query's pose `T̂_q` in the map's own frame; a user wants it in the frame of the
poses they gave. Near view `i` the two frames are related by `A_i = T_i⁻¹ T̂_i` (map world → given world), so
the query's pose in the given frame, as seen from view `i`, is `T̂_q A_i⁻¹ = T̂_q T̂_i⁻¹ T_i` (exactly `T_i`
for `q = i`).
PnP does this implicitly: it triangulates with the given poses of the images it retrieved.

- `map_optimal_poses`: at mapping time, refine every mapping view from its given pose against the finished
  map (Gauss-Newton, default options but a tighter stopping rule, the training resolution). The map-optimal
  pose is a small correction: a refinement that moves the view further than `MAX_OFFSET_DEPTH_FRACTION` of its
  median rendered depth or `MAX_OFFSET_DEG` has left the basin (a poorly constrained view of a small map drifts
  along a low-cost valley: 85 cm on a 6-view test map) and the given pose is kept.
- `align_pose`: at localization time, take the `k` anchors (mapping views with both poses) nearest to the
  refined pose among those looking within `max_angle_deg` of its direction, and average their corrections in
  the tangent space at `T̂_q` with weights `1 / (distance + ε)` (`ε`: a tenth of the median spacing of the
  anchors, so that the rule is free of the map's units).

Measured on redkitchen (50 mapping views, 50 queries, `scripts/bench_localize.py`): Gauss-Newton's median
error against the dataset's poses drops from 1.28 cm / 0.43° to 0.78 cm / 0.26° (PnP: 1.04 cm / 0.37°). A
10-view map fits its views almost exactly (median offset 0.05 mm) and alignment changes nothing there.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from logs import _core
from logs.errors import InputError
from logs.evaluate import pose_errors
from logs.geometry import camera_center, exp_se3, invert, log_se3

MAX_OFFSET_DEPTH_FRACTION = 0.05  # a map-optimal pose moves less than this x the view's median depth
MAX_OFFSET_DEG = 3.0  # ... and less than this rotation (measured offsets: 0.9 cm / 0.36° at 50 views)
_BLOCK = 128  # rows of the distance matrix held at once by `nearest_other_distance`


def nearest_other_distance(points: np.ndarray) -> np.ndarray:
    """``[N]``: the distance of each of ``[N, 3]`` points (N ≥ 2) to its nearest other point.

    Brute force in blocks of rows (``3 · _BLOCK · N`` floats at once): a map's anchors are its mapping views,
    few enough for that, and it keeps scipy (about 40 MB resident) out of the localization process."""
    points = np.asarray(points, dtype=np.float64)
    nearest = np.empty(len(points))
    for start in range(0, len(points), _BLOCK):
        block = points[start : start + _BLOCK]
        d2 = ((block[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
        d2[np.arange(len(block)), np.arange(start, start + len(block))] = np.inf
        nearest[start : start + len(block)] = np.sqrt(d2.min(axis=1))
    return nearest


def map_optimal_poses(
    gaussians: _core.Gaussians,
    cameras: Sequence[_core.Camera],
    colors: Sequence[np.ndarray],
    poses: Sequence[np.ndarray],
) -> tuple[list[np.ndarray], list[int]]:
    """The pose at which the map best renders each mapping view (Gauss-Newton from its given pose), and the
    indices of the views whose refinement moved too far (`MAX_OFFSET_DEPTH_FRACTION`, `MAX_OFFSET_DEG`) and
    keep their given pose."""
    out, kept = [], []
    # Tighter stopping than a query's (1 mm / 0.3 %): the anchors correct every query near them, and at mapping
    # time the polish costs nothing measurable (the 50 redkitchen views: 37 s either way).
    options = _core.RefineOptions(
        optimizer=_core.Optimizer.GAUSS_NEWTON, min_step=1e-4, min_relative_decrease=1e-3
    )
    for i, (camera, color, pose) in enumerate(zip(cameras, colors, poses, strict=True)):
        given = np.asarray(pose, dtype=np.float64)
        result = _core.refine_pose(gaussians, camera, color, given, options=options)
        refined = np.asarray(result.cam_from_world, dtype=np.float64)
        render = _core.render(gaussians, camera, given)
        depths = render.depth[render.occupancy > 0.5]
        shift_m, shift_deg = pose_errors(refined, given)
        if (
            depths.size == 0
            or shift_m > MAX_OFFSET_DEPTH_FRACTION * float(np.median(depths))
            or (shift_deg > MAX_OFFSET_DEG)
        ):
            refined = given
            kept.append(i)
        out.append(refined)
    return out, kept


@dataclass
class Alignment:
    """What `align_pose` did for one query: the anchors used, their weights, the size of the correction."""

    anchors: list[str]
    weights: list[float]
    translation: float  # camera-centre shift, map units
    rotation_deg: float


class Anchors:
    """Mapping views with their given (`cam_from_world`) and map-optimal (`map_cam_from_world`) poses."""

    def __init__(
        self,
        names: Sequence[str],
        given: Sequence[np.ndarray],
        map_optimal: Sequence[np.ndarray],
        *,
        k: int = 3,
        max_angle_deg: float = 60.0,
    ) -> None:
        if not names or not (len(names) == len(given) == len(map_optimal)):
            raise InputError(
                f"anchors need as many given as map-optimal poses, and at least one ({len(names)})"
            )
        if k < 1:
            raise InputError(f"the number of anchors per query must be ≥ 1, got {k}")
        self.names = list(names)
        self.k, self.max_angle_deg = k, max_angle_deg
        map_optimal = [np.asarray(p, dtype=np.float64) for p in map_optimal]
        # A_i⁻¹ = T̂_i⁻¹ T_i: the query's pose seen from view i is T̂_q A_i⁻¹.
        self.given_from_map = [
            invert(m) @ np.asarray(g, dtype=np.float64) for m, g in zip(map_optimal, given, strict=True)
        ]
        self.centres = np.array([camera_center(p) for p in map_optimal])
        self.axes = np.array([p[2, :3] for p in map_optimal])  # optical axes in the world frame
        median_spacing = (
            float(np.median(nearest_other_distance(self.centres))) if len(self.names) > 1 else 0.0
        )
        self.eps = max(0.1 * median_spacing, 1e-12)

    def align_pose(self, cam_from_world: np.ndarray) -> tuple[np.ndarray, Alignment]:
        """`cam_from_world` (the map's frame) expressed in the frame of the given poses around it."""
        pose = np.asarray(cam_from_world, dtype=np.float64)
        distance = np.linalg.norm(self.centres - camera_center(pose), axis=1)
        angle = np.degrees(np.arccos(np.clip(self.axes @ pose[2, :3], -1.0, 1.0)))
        candidates = np.flatnonzero(angle <= self.max_angle_deg)
        if candidates.size == 0:  # nothing looks the same way: the nearest views are still the best guess
            candidates = np.arange(len(self.names))
        chosen = candidates[np.argsort(distance[candidates], kind="stable")[: self.k]]
        weights = 1.0 / (distance[chosen] + self.eps)
        weights /= weights.sum()
        tangent = np.zeros(6)
        for i, w in zip(chosen, weights, strict=True):
            seen_from_i = pose @ self.given_from_map[i]
            tangent += w * log_se3(seen_from_i @ invert(pose))
        aligned = exp_se3(tangent) @ pose
        shift, turn = pose_errors(aligned, pose)
        info = Alignment([self.names[i] for i in chosen], weights.tolist(), float(shift), float(turn))
        return aligned, info
