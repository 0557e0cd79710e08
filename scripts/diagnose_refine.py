"""Where does photometric refinement end up relative to the ground truth, on a map's own views and on its
queries? Separates what the refiner can do from what the map (and the ground truth) allow. Not a test.

For every `--step`-th mapping view and query view:
- "from GT": refinement started AT the ground-truth pose; how far it drifts is how far the objective's
  optimum lies from the ground truth (0 for a map that renders the view exactly as photographed).
- "from perturbed GT": started from the ground truth moved by `--perturb-cm` along a random direction and
  rotated by `--perturb-deg` about a random axis (seeded); the error after refinement is what the refiner
  recovers. On mapping views (the map was fitted to their poses) this is the refiner's own accuracy.

    python scripts/diagnose_refine.py MAP_DIR [--step 3] [--refiner gauss-newton|adam] [--json OUT]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from logs import _core
from logs.datasets import load_dataset
from logs.datasets.base import Frame
from logs.datasets.images import load_color
from logs.evaluate import pose_errors
from logs.fileio import write_json
from logs.localize import query_frames_from_dataset
from logs.mapdir import Map
from logs.mapping import camera_of
from logs.perturb import apply_perturbation, tangent_from_motion


def random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def refine_errors(
    gaussians: _core.Gaussians,
    camera: _core.Camera,
    color: np.ndarray,
    frame: Frame,
    init: np.ndarray,
    refiner: str,
) -> tuple[float, float]:
    out = _core.refine_pose(gaussians, camera, color, init, options=_core.RefineOptions(optimizer=refiner))
    return pose_errors(out.cam_from_world, frame.cam_from_world)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("--step", type=int, default=3)
    parser.add_argument("--refiner", default="gauss-newton", choices=("gauss-newton", "adam"))
    parser.add_argument("--perturb-cm", type=float, default=1.5)
    parser.add_argument("--perturb-deg", type=float, default=0.5)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    map_ = Map.load(args.map_dir)
    info, gaussians, downscale = map_.info, map_.gaussians, map_.info.downscale
    by_name = load_dataset(Path(info.dataset_path), info.dataset_format, **info.dataset_options).by_name()
    groups = {
        "mapping": [by_name[v.name] for v in info.mapping],
        "query": query_frames_from_dataset(Path(info.dataset_path), info.dataset_format, None, info),
    }
    rng = np.random.default_rng(0)
    summary: dict = {}
    for group, frames in groups.items():
        rows = []
        for frame in frames[:: args.step]:
            gt = frame.cam_from_world
            color, intrinsics = load_color(frame, downscale)
            camera = camera_of(intrinsics)
            drift = refine_errors(gaussians, camera, color, frame, gt, args.refiner)
            delta = tangent_from_motion(
                random_unit(rng) * args.perturb_cm / 100, random_unit(rng) * np.radians(args.perturb_deg)
            )
            init = apply_perturbation(gt, delta)
            recovered = refine_errors(gaussians, camera, color, frame, init, args.refiner)
            rows.append((100 * drift[0], drift[1], 100 * recovered[0], recovered[1]))
            print(
                f"{group} {frame.name}: from GT drifts {rows[-1][0]:.2f} cm {rows[-1][1]:.3f}°; "
                f"from perturbed GT ends at {rows[-1][2]:.2f} cm {rows[-1][3]:.3f}°",
                flush=True,
            )
        med = np.median(np.array(rows), axis=0)
        summary[group] = {
            "views": len(rows),
            "median_drift_from_gt_cm": med[0],
            "median_drift_from_gt_deg": med[1],
            "median_error_from_perturbed_cm": med[2],
            "median_error_from_perturbed_deg": med[3],
        }
    print(f"refiner {args.refiner}, perturbation {args.perturb_cm} cm / {args.perturb_deg}°")
    for group, s in summary.items():
        print(
            f"{group:8s} ({s['views']} views): from GT drifts {s['median_drift_from_gt_cm']:.2f} cm "
            f"{s['median_drift_from_gt_deg']:.3f}°; from perturbed GT {s['median_error_from_perturbed_cm']:.2f} cm "
            f"{s['median_error_from_perturbed_deg']:.3f}° (medians)"
        )
    if args.json:
        write_json(args.json, summary)


if __name__ == "__main__":
    main()
