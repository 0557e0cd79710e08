"""Re-initialisation from features matched against renders: a wider basin for photometric refinement.

Photometric refinement only converges from poses whose render overlaps the query closely (a few degrees, a
few per cent of the scene depth). From a start further off (the δm preset of the pose-recovery protocol:
20–40°), `reinitialize` renders the map at the start pose (colour and depth), matches SIFT features of the
render and the query (`logs.features`: COLMAP's SIFT, mutual nearest neighbours with the ratio test), lifts
the render's keypoints to 3D with the rendered depth where the map is opaque, and solves PnP-RANSAC
(`logs.coarse.pnp_ransac`) for the query. Each accepted round renders at the new pose and matches again (the
overlap grows as the pose improves); a round with too few inliers keeps the pose it started from, so a start
the map cannot explain is returned unchanged. When the first round finds too few inliers (the render at the
start shares too little with the query: a start rotated 30° away), a coarse rotation search renders the map
from the start's camera centre turned by ±`search_deg` about its x and y axes and continues from the one
whose matches give the most PnP inliers. Uses the map and the query image only, never the true pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from logs import _core
from logs.coarse import pnp_ransac
from logs.datasets.base import Intrinsics
from logs.evaluate import pose_errors
from logs.features import SiftConfig, extract_sift, match_mutual_nn
from logs.geometry import camera_of, exp_se3, invert
from logs.sfm import colmap_camera

_GREY = np.array([0.299, 0.587, 0.114], np.float32)


@dataclass(frozen=True)
class ReinitConfig:
    rounds: int = 3  # render -> match -> PnP rounds (stops early when the pose stops moving)
    # A round with fewer PnP inliers keeps its starting pose. 15, not 20: chosen on the validation half of the
    # fern queries (the δm preset, seed 0: its two failures were turns of the search with 17-19 and 15
    # inliers); docs/benchmarks.md has the other seeds.
    min_inliers: int = 15
    min_opacity: float = 0.95  # render keypoints are lifted only where the map is this opaque
    ransac_max_error: float = 4.0  # px, at the query's resolution
    converged_m: float = 1e-3  # a round that moves the pose less than this (map units) and ...
    converged_deg: float = 0.1  # ... this ends the rounds
    seed: int = 0
    search_deg: tuple[float, ...] = (20.0, 35.0)  # rotation search: turn the start by ± these about x and y


def reinitialize(
    gaussians: _core.Gaussians,
    intrinsics: Intrinsics,
    query_color: np.ndarray,
    start_cam_from_world: np.ndarray,
    config: ReinitConfig | None = None,
) -> tuple[np.ndarray, dict]:
    """``(cam_from_world, record)``: the pose after the accepted render-and-match rounds from the start (the
    start itself when none is accepted), and what each round found (``rounds``: matches, inliers, accepted,
    and for the rotation search the turn it tried)."""
    cfg = config or ReinitConfig()
    camera = camera_of(intrinsics)
    colmap_cam = colmap_camera(intrinsics)
    query = extract_sift(np.ascontiguousarray(np.asarray(query_color, np.float32) @ _GREY))

    def attempt(at: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """One render -> match -> PnP from ``at``: (the pose found or None, what it found)."""
        render = _core.render(gaussians, camera, at)
        grey = np.ascontiguousarray(np.clip(render.color, 0.0, 1.0) @ _GREY)
        rendered = extract_sift(grey, SiftConfig())
        matches = match_mutual_nn(query.descriptors, rendered.descriptors)
        entry: dict = {"matches": int(len(matches)), "inliers": 0, "accepted": False}
        if len(matches) < cfg.min_inliers:
            return None, entry
        xy = rendered.keypoints[matches[:, 1]]
        col = np.clip(np.rint(xy[:, 0] - 0.5).astype(int), 0, intrinsics.width - 1)
        row = np.clip(np.rint(xy[:, 1] - 0.5).astype(int), 0, intrinsics.height - 1)
        depth = render.depth[row, col]
        lifted = (render.occupancy[row, col] >= cfg.min_opacity) & (depth > 0)
        if int(lifted.sum()) < cfg.min_inliers:
            return None, entry
        # Back-project the render's pixels (pixel centres at +0.5, as the renderer) into the world.
        xy, depth = xy[lifted].astype(np.float64), depth[lifted].astype(np.float64)
        cam_points = np.stack(
            [
                (xy[:, 0] - intrinsics.cx) / intrinsics.fx * depth,
                (xy[:, 1] - intrinsics.cy) / intrinsics.fy * depth,
                depth,
            ],
            axis=1,
        )
        world_from_cam = invert(at)
        points3d = cam_points @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        points2d = query.keypoints[matches[lifted, 0]].astype(np.float64)
        found, num_inliers, mask = pnp_ransac(
            points2d, points3d, colmap_cam, cfg.ransac_max_error, 0.01, cfg.seed
        )
        entry["inliers"] = int(mask.sum()) if found is not None else num_inliers
        if found is None or int(mask.sum()) < cfg.min_inliers:
            return None, entry
        entry["accepted"] = True
        return found, entry

    pose = np.asarray(start_cam_from_world, dtype=np.float64)
    found, entry = attempt(pose)
    rounds = [entry]
    if found is None and cfg.search_deg:
        # Rotation search: the start's camera turned about its own x and y axes (its centre kept).
        best: tuple[np.ndarray, int] | None = None
        for axis in (0, 1):
            for angle in (a * sign for a in cfg.search_deg for sign in (1.0, -1.0)):
                turn = np.eye(4)
                turn[:3, :3] = exp_se3(np.r_[0.0, 0.0, 0.0, np.radians(angle) * np.eye(3)[axis]])[:3, :3]
                candidate, entry = attempt(turn @ pose)
                entry["search"] = {"axis": "xy"[axis], "deg": angle}
                rounds.append(entry)
                if candidate is not None and (best is None or entry["inliers"] > best[1]):
                    best = (candidate, entry["inliers"])
        found = None if best is None else best[0]
    for _ in range(cfg.rounds - 1):
        if found is None:
            break
        moved_m, moved_deg = pose_errors(found, pose)
        pose = found
        if moved_m < cfg.converged_m and moved_deg < cfg.converged_deg:
            found = None
            break
        found, entry = attempt(pose)
        rounds.append(entry)
    if found is not None:
        pose = found
    return pose, {"rounds": rounds, "accepted": any(r["accepted"] for r in rounds)}
