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
from logs.evaluate import evaluate, pose_errors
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
    names = sorted(start)
    halves = {name: query_half(name, position) for position, name in enumerate(names)}
    truth = {name: frames[name].cam_from_world for name in names}
    before = {name: np.asarray(start[name]) for name in names}
    for text in args.variants:
        config = parse_variant(text)
        after = {}
        for name in names:
            frame = frames[name]
            result = refine_with_depth(views, load_frame_depth(frame), frame.intrinsics, before[name], config)
            after[name] = result.cam_from_world
            if args.per_query:
                (t0, r0), (t1, r1) = (
                    pose_errors(before[name], truth[name]),
                    pose_errors(after[name], truth[name]),
                )
                print(
                    f"{name} {halves[name]:10} {100 * t0:6.2f} cm {r0:5.2f}° -> {100 * t1:6.2f} cm {r1:5.2f}° "
                    f"applied={result.applied} views={result.views} n={result.correspondences} "
                    f"rms={100 * result.rms_residual:.2f} cm {result.reason or ''}"
                )
        parts = []
        for half in ("validation", "report", "all"):
            subset = [n for n in names if half == "all" or halves[n] == half]
            e0, e1 = (
                evaluate({n: est[n] for n in subset}, {n: truth[n] for n in subset})
                for est in (before, after)
            )
            parts.append(
                f"{half} {100 * e0.median_translation_m:.2f} cm / {e0.median_rotation_deg:.2f}° -> "
                f"{100 * e1.median_translation_m:.2f} cm / {e1.median_rotation_deg:.2f}° "
                f"({100 * e1.recall['5cm_5deg']:.0f} % at 5 cm, 5°)"
            )
        print(f"[{text or 'defaults'}] " + " | ".join(parts), flush=True)


if __name__ == "__main__":
    main()
