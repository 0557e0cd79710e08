"""Measure the multi-view-stereo depth prior against 7-Scenes sensor depth (not a test).

Mapping frames of the shared redkitchen data: "10" = frames 0, 100, ..., 900; "50" = frame numbers that are
multiples of 20. Images are read at half size (320x240, fx = fy = 262.5) through the package's dataset reader;
the sensor depth (depth camera, f = 585) is registered onto the colour grid by it. Each view is swept against
its nearest mapping views (camera-centre distance, optical axes within --max-angle degrees) with fixed depth
bounds (no use of the sensor depth), then all views are filtered by mutual consistency.

Reports, pooled over the views, for each confidence threshold: the fraction of pixels with a prior (of all
pixels, and of the pixels with sensor depth), and against the sensor depth the median absolute and relative
error and the fractions within 5 cm and within 10 %; and the time per view.

    PYTHONPATH=python python scripts/eval_mvs_depth.py --maps 10 50 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from logs import _core
from logs.datasets import load_dataset
from logs.datasets.images import load_frame

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
MAPS = {"10": range(0, 1000, 100), "50": range(0, 1000, 20)}


def neighbours_of(
    poses: list[np.ndarray], count: int, max_angle_deg: float, min_baseline: float = 0.0
) -> list[list[int]]:
    """For each view, the `count` nearest views by camera centre at least `min_baseline` away whose optical
    axes are within the angle (the nearest views regardless of both when none qualifies)."""
    centres = np.array([-p[:3, :3].T @ p[:3, 3] for p in poses])
    axes = np.array([p[2, :3] for p in poses])
    cos_limit = np.cos(np.radians(max_angle_deg))
    out = []
    for v in range(len(poses)):
        dist = np.linalg.norm(centres - centres[v], axis=1)
        order = [u for u in np.argsort(dist, kind="stable") if u != v]
        close = [u for u in order if axes[u] @ axes[v] >= cos_limit and dist[u] >= min_baseline]
        out.append([int(u) for u in (close or order)[:count]])
    return out


def _centre(cam_from_world: np.ndarray) -> np.ndarray:
    return -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]


def error_table(
    priors: list[np.ndarray],
    confidences: list[np.ndarray],
    sensors: list[np.ndarray],
    thresholds: list[float],
) -> list[dict]:
    """Pooled figures of the priors against the sensor depths, one row per confidence threshold."""
    prior = np.concatenate([p.ravel() for p in priors])
    conf = np.concatenate([c.ravel() for c in confidences])
    sensor = np.concatenate([s.ravel() for s in sensors])
    has_sensor = sensor > 0
    rows = []
    for tau in thresholds:
        valid = (prior > 0) & (conf >= tau)
        both = valid & has_sensor
        abs_err = np.abs(prior[both] - sensor[both])
        rel_err = abs_err / sensor[both]
        rows.append(
            {
                "min_confidence": tau,
                "valid_fraction": float(valid.mean()),
                "valid_fraction_of_sensor": float(both.sum() / max(has_sensor.sum(), 1)),
                "pixels_compared": int(both.sum()),
                "median_abs_m": float(np.median(abs_err)) if both.any() else float("nan"),
                "median_rel": float(np.median(rel_err)) if both.any() else float("nan"),
                "within_5cm": float((abs_err <= 0.05).mean()) if both.any() else float("nan"),
                "within_10pc": float((rel_err <= 0.10).mean()) if both.any() else float("nan"),
            }
        )
    return rows


def evaluate(map_name: str, args: argparse.Namespace) -> dict:
    dataset = load_dataset(args.data, "7scenes")
    by_name = {f.name: f for f in dataset.frames}
    frames = [by_name[f"frame-{i:06d}"] for i in MAPS[map_name]]
    images, sensors, cameras, poses = [], [], [], []
    for frame in frames:
        rgb, depth, intr = load_frame(frame, downscale=args.downscale)
        images.append(rgb)
        sensors.append(depth if depth is not None else np.zeros(rgb.shape[:2], np.float32))
        cameras.append(_core.Camera(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height))
        poses.append(np.asarray(frame.cam_from_world, dtype=np.float64))
    neighbours = neighbours_of(poses, args.neighbours, args.max_angle, args.min_baseline)
    options = {
        "num_planes": args.num_planes,
        "window": args.window,
        "best_k": args.best_k,
        "min_ncc": args.min_ncc,
    }
    swept, sweep_seconds, sweep_cpu_seconds = [], [], []
    for v in range(len(frames)):
        start, start_cpu = time.perf_counter(), time.process_time()
        depth, conf = _core.mvs_depth(
            images[v],
            cameras[v],
            poses[v],
            [images[u] for u in neighbours[v]],
            [cameras[u] for u in neighbours[v]],
            [poses[u] for u in neighbours[v]],
            depth_min=args.depth_min,
            depth_max=args.depth_max,
            **options,
        )
        sweep_seconds.append(time.perf_counter() - start)
        sweep_cpu_seconds.append(time.process_time() - start_cpu)
        swept.append((depth, conf))
    start = time.perf_counter()
    filtered = _core.mvs_filter(
        [d for d, _ in swept],
        [c for _, c in swept],
        cameras,
        poses,
        neighbours,
        max_relative_depth_error=args.max_relative_depth_error,
        max_reprojection_error=args.max_reprojection_error,
        min_consistent_views=args.min_consistent_views,
        min_support=args.min_support,
    )
    filter_seconds = time.perf_counter() - start
    return {
        "map": map_name,
        "views": len(frames),
        "neighbours_per_view": float(np.mean([len(n) for n in neighbours])),
        "baseline_median_m": float(
            np.median(
                [
                    np.linalg.norm(_centre(poses[u]) - _centre(poses[v]))
                    for v in range(len(frames))
                    for u in neighbours[v]
                ]
            )
        ),
        "threads": _core.num_threads(),
        "options": options
        | {
            "depth_min": args.depth_min,
            "depth_max": args.depth_max,
            "max_relative_depth_error": args.max_relative_depth_error,
            "max_reprojection_error": args.max_reprojection_error,
            "min_consistent_views": args.min_consistent_views,
            "min_support": args.min_support,
        },
        "sweep_s_per_view_median": float(np.median(sweep_seconds)),
        # CPU time of all threads: what the sweep costs when the machine is shared (wall time then depends
        # on the load).
        "sweep_cpu_s_per_view_median": float(np.median(sweep_cpu_seconds)),
        "load_average_1min": os.getloadavg()[0],
        "filter_s_total": filter_seconds,
        "swept": error_table([d for d, _ in swept], [c for _, c in swept], sensors, [0.0]),
        "filtered": error_table([d for d, _ in filtered], [c for _, c in filtered], sensors, args.thresholds),
    }


def print_result(result: dict) -> None:
    print(
        f"\nmap {result['map']}: {result['views']} views, {result['neighbours_per_view']:.1f} neighbours each, "
        f"median baseline {result['baseline_median_m']:.2f} m, {result['threads']} threads; sweep "
        f"{1e3 * result['sweep_s_per_view_median']:.0f} ms/view wall, "
        f"{1e3 * result['sweep_cpu_s_per_view_median']:.0f} ms CPU (medians; load {result['load_average_1min']:.1f}), "
        f"filter {1e3 * result['filter_s_total']:.0f} ms for all views"
    )
    header = "               conf>=  valid  valid/sensor  median_abs_cm  median_rel_%  <=5cm_%  <=10%_%"
    print(header)
    for label in ("swept", "filtered"):
        for row in result[label]:
            print(
                f"  {label:9s}   {row['min_confidence']:4.2f}  {100 * row['valid_fraction']:5.1f}%"
                f"  {100 * row['valid_fraction_of_sensor']:11.1f}%  {100 * row['median_abs_m']:13.2f}"
                f"  {100 * row['median_rel']:12.2f}  {100 * row['within_5cm']:7.1f}  {100 * row['within_10pc']:7.1f}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--maps", nargs="+", choices=sorted(MAPS), default=["10", "50"])
    parser.add_argument("--downscale", type=float, default=2.0)
    parser.add_argument("--neighbours", type=int, default=3)
    parser.add_argument("--max-angle", type=float, default=60.0)
    parser.add_argument("--min-baseline", type=float, default=0.0, help="metres between neighbour centres")
    parser.add_argument("--depth-min", type=float, default=0.3)
    parser.add_argument("--depth-max", type=float, default=6.0)
    parser.add_argument("--num-planes", type=int, default=96)
    parser.add_argument("--window", type=int, default=7)
    parser.add_argument("--best-k", type=int, default=2)
    parser.add_argument("--min-ncc", type=float, default=None)
    parser.add_argument("--max-relative-depth-error", type=float, default=None)
    parser.add_argument("--max-reprojection-error", type=float, default=None)
    parser.add_argument("--min-consistent-views", type=int, default=None)
    parser.add_argument("--min-support", type=int, default=None)
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.5])
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args()
    results = []
    for map_name in args.maps:
        result = evaluate(map_name, args)
        print_result(result)
        results.append(result)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
