"""Benchmark of the coarse localization baseline (SIFT map + retrieval + covisibility + PnP) on 7-Scenes.

Builds a map from the redkitchen frames with index a multiple of ``--map-step`` (default 20: 50 frames; 100:
10 frames), localizes the frames with index 10 mod 20, and prints the median translation / rotation error,
the recalls at (1 cm, 1°), (2 cm, 2°), (5 cm, 5°), failures with their reasons, the mapping time and the
per-stage query timings. Not a test: it takes minutes.

    PYTHONPATH=python python scripts/bench_coarse.py --map-step 20
    PYTHONPATH=python python scripts/bench_coarse.py --map-step 100
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from logs.coarse import CoarseConfig, CoarseLocalizer
from logs.datasets import load_dataset
from logs.fileio import write_json
from logs.retrieval import build_retrieval_index
from logs.sfm import SfmConfig, triangulate

DEFAULT_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


def pose_errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Camera-centre distance (same unit as the poses) and rotation angle (degrees)."""
    center_est = -estimate[:3, :3].T @ estimate[:3, 3]
    center_gt = -truth[:3, :3].T @ truth[:3, 3]
    r = estimate[:3, :3] @ truth[:3, :3].T
    angle = math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(center_est - center_gt)), angle


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--map-step", type=int, default=20, help="mapping frames: index multiple of this")
    parser.add_argument("--map-dir", type=Path, default=None, help="keep the map here (default: temp dir)")
    parser.add_argument("--top-k", type=int, default=CoarseConfig().top_k)
    parser.add_argument("--verification", choices=["poses", "ransac"], default=SfmConfig().verification)
    parser.add_argument("--drop-two-view", action="store_true", help="COLMAP default: drop two-view tracks")
    parser.add_argument("--depth-points", action="store_true", help="add back-projected sensor-depth points")
    parser.add_argument(
        "--match-triangulated-only", action="store_true", help="match queries only to triangulated keypoints"
    )
    parser.add_argument("--json", type=Path, default=None, help="write per-query results here")
    args = parser.parse_args()

    frames = load_dataset(args.data.resolve(), "7scenes", flat_split_every=None).frames
    index = {f.name: int(f.name.split("-")[-1]) for f in frames}
    mapping = [f for f in frames if index[f.name] % args.map_step == 0]
    queries = [f for f in frames if index[f.name] % 20 == 10]
    print(f"map: {len(mapping)} frames (index % {args.map_step} == 0), queries: {len(queries)}")

    sfm_config = replace(
        SfmConfig(),
        verification=args.verification,
        keep_two_view_tracks=not args.drop_two_view,
        depth_points=args.depth_points,
    )
    with tempfile.TemporaryDirectory(prefix="bench-coarse-") as tmp:
        map_dir = args.map_dir or Path(tmp) / "map"
        t0 = time.perf_counter()
        model = triangulate(mapping, map_dir, sfm_config)
        t1 = time.perf_counter()
        build_retrieval_index(map_dir)
        t2 = time.perf_counter()
        stats = model.stats
        print(
            f"mapping: {t2 - t0:.1f} s (features {stats['time_features_s']:.1f} s, matching "
            f"{stats['time_matching_s']:.1f} s over {stats['num_pairs']} pairs, triangulation "
            f"{stats['time_triangulation_s']:.1f} s, retrieval index {t2 - t1:.1f} s)"
        )
        print(
            f"  {stats['num_points']} points ({stats['num_two_view_points']} two-view, mean track "
            f"{stats['mean_track_length']:.2f}), {stats['num_verified_pairs']} verified pairs"
            + (f", {stats['num_depth_points']} depth points" if "num_depth_points" in stats else "")
        )

        localizer = CoarseLocalizer.load(
            map_dir,
            replace(CoarseConfig(), top_k=args.top_k, match_triangulated_only=args.match_triangulated_only),
        )
        rows = []
        for query in queries:
            result = localizer.localize_frame(query)
            row = {"name": query.name, "status": result.status, "reason": result.reason}
            row.update({f"time_{k}": v for k, v in result.timings.items()})
            row["inliers"] = result.num_inliers
            if result.status == "ok":
                row["t_err"], row["r_err"] = pose_errors(result.cam_from_world, query.cam_from_world)
            rows.append(row)

    ok = [r for r in rows if r["status"] == "ok"]
    t_err = np.array([r["t_err"] for r in ok] + [np.inf] * (len(rows) - len(ok)))
    r_err = np.array([r["r_err"] for r in ok] + [np.inf] * (len(rows) - len(ok)))
    print(f"queries: {len(rows)}, localized: {len(ok)}")
    for r in rows:
        if r["status"] != "ok":
            print(f"  failed {r['name']}: {r['reason']}")
    print(
        f"median error: {100 * np.median(t_err):.2f} cm / {np.median(r_err):.3f} deg (failures count as inf)"
    )
    for cm, deg in [(1, 1), (2, 2), (3, 3), (5, 5)]:
        recall = np.mean((t_err < cm / 100) & (r_err < deg))
        print(f"  recall ({cm} cm, {deg} deg): {100 * recall:.1f} %")
    print("per-query time, median [max] ms:")
    for key in [k for k in rows[0] if k.startswith("time_")]:
        values = np.array([r[key] for r in rows if key in r]) * 1000
        print(f"  {key[5:]:<10} {np.median(values):8.1f}  [{values.max():.1f}]")
    print(f"median inliers: {np.median([r['inliers'] for r in rows]):.0f}")
    if args.json:
        write_json(args.json, rows)


if __name__ == "__main__":
    main()
