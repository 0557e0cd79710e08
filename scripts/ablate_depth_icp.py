"""Settings of the depth ICP (`logs.depth_icp`) tried on saved photometric poses (not a test).

Takes the poses of `scripts/bench_localize.py MAP --depth --poses-json P` (its "GN RGB-D no ICP" variant: Gauss-
Newton RGB-D from PnP, before the ICP) and runs the ICP from each with every ``DepthIcpConfig`` variant given,
against the map's ``depth_grid.npz``; medians and recall at (5 cm, 5°) on the validation half, the report half
and all queries (`bench_localize.query_half`). Choose on the validation half.

    python scripts/ablate_depth_icp.py MAP P.json [VARIANT ...] [--per-query]
    VARIANT: key=value,... of DepthIcpConfig (e.g. views=4 or query_stride=6,views=3); "" the defaults
"""

from __future__ import annotations

import argparse
import json
from dataclasses import fields
from pathlib import Path

import numpy as np
from bench_localize import query_half

from logs.datasets import load_dataset
from logs.datasets.images import load_frame_depth
from logs.depth_icp import DepthIcpConfig, grid_views, refine_with_depth
from logs.evaluate import pose_errors
from logs.mapdir import Map

START = "GN RGB-D no ICP"


def parse_variant(text: str) -> DepthIcpConfig:
    kinds = {f.name: f.type for f in fields(DepthIcpConfig)}
    settings: dict[str, object] = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        if key not in kinds:
            raise SystemExit(f"unknown DepthIcpConfig setting {key!r}; known: {', '.join(kinds)}")
        settings[key] = int(value) if kinds[key] == "int" else float(value)
    return DepthIcpConfig(**settings)  # type: ignore[arg-type]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("poses_json", type=Path)
    parser.add_argument("variants", nargs="*", default=[""])
    parser.add_argument("--per-query", action="store_true", help="print each query's errors before and after")
    args = parser.parse_args()
    m = Map.load(args.map_dir)
    grid = m.depth_grid()
    if grid is None:
        raise SystemExit(f"{args.map_dir}: the map has no depth grid")
    views = grid_views(grid, {v.name: (v.pose(), v.intrinsics) for v in m.info.mapping})
    start = json.loads(args.poses_json.read_text())[START]
    frames = load_dataset(
        Path(m.info.dataset_path), m.info.dataset_format, **m.info.dataset_options
    ).by_name()
    for text in args.variants:
        config = parse_variant(text)
        rows = []
        for position, name in enumerate(sorted(start)):
            frame, pose = frames[name], np.asarray(start[name])
            result = refine_with_depth(
                views, grid.stride, load_frame_depth(frame), frame.intrinsics, pose, config
            )
            before = pose_errors(pose, frame.cam_from_world)
            after = pose_errors(result.cam_from_world, frame.cam_from_world)
            rows.append((query_half(name, position), 100 * before[0], before[1], 100 * after[0], after[1]))
            if args.per_query:
                print(
                    f"{name} {rows[-1][0]:10} {rows[-1][1]:6.2f} cm {before[1]:5.2f}° -> {rows[-1][3]:6.2f} cm "
                    f"{after[1]:5.2f}° applied={result.applied} views={result.views} "
                    f"n={result.correspondences} rms={100 * result.rms_residual:.2f} cm {result.reason or ''}"
                )
        parts = []
        for half in ("validation", "report", "all"):
            e = np.array([r[1:] for r in rows if half == "all" or r[0] == half])
            recall = 100 * np.mean((e[:, 2] < 5) & (e[:, 3] < 5))
            parts.append(
                f"{half} {np.median(e[:, 0]):.2f} cm / {np.median(e[:, 1]):.2f}° -> "
                f"{np.median(e[:, 2]):.2f} cm / {np.median(e[:, 3]):.2f}° ({recall:.0f} % at 5 cm, 5°)"
            )
        print(f"[{text or 'defaults'}] " + " | ".join(parts), flush=True)


if __name__ == "__main__":
    main()
