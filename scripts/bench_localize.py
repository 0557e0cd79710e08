"""Measure localization on a map (not a test): PnP only, Adam and Gauss-Newton refinement, RGB and RGB-D,
all from the same coarse (PnP) pose per query, with the median time of each stage; refined poses aligned to the
mapping poses (the default) and in the map's own frame.

    python scripts/bench_localize.py MAP_DIR [--limit N] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from logs.evaluate import evaluate, markdown_table
from logs.features import read_grey
from logs.fileio import write_json
from logs.localize import LocalizeConfig, Localizer, query_frames_from_dataset

VARIANTS = {
    "Adam RGB": LocalizeConfig(refiner="adam"),
    "GN RGB": LocalizeConfig(refiner="gauss-newton"),
    "Adam RGB-D": LocalizeConfig(refiner="adam", use_depth=True),
    "GN RGB-D": LocalizeConfig(refiner="gauss-newton", use_depth=True),
}
# The same refinement's pose in the map's own frame, before alignment to the mapping poses (no second run).
MAP_FRAME = {"Adam RGB": "Adam RGB, map frame", "GN RGB": "GN RGB, map frame"}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("--limit", type=int)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    localizers = {name: Localizer(args.map_dir, cfg) for name, cfg in VARIANTS.items()}
    base = next(iter(localizers.values()))
    frames = query_frames_from_dataset(
        Path(base.info.dataset_path), base.info.dataset_format, None, base.info
    )[: args.limit]
    truth = {f.name: f.cam_from_world for f in frames}
    estimates: dict[str, dict] = {"PnP": {}} | {name: {} for name in [*MAP_FRAME.values(), *VARIANTS]}
    times: dict[str, list[float]] = {"coarse": []} | {name: [] for name in VARIANTS}
    iterations: dict[str, list[int]] = {name: [] for name in VARIANTS}
    for k, frame in enumerate(frames):
        t0 = time.perf_counter()
        coarse = base.coarse.localize(read_grey(frame.image_path), frame.intrinsics)
        times["coarse"].append(time.perf_counter() - t0)
        for stage, seconds in coarse.timings.items():
            times.setdefault(f"coarse {stage}", []).append(seconds)
        estimates["PnP"][frame.name] = coarse.cam_from_world
        for name, loc in localizers.items():
            if not coarse.ok:
                estimates[name][frame.name] = None
                if name in MAP_FRAME:
                    estimates[MAP_FRAME[name]][frame.name] = None
                continue
            t0 = time.perf_counter()
            out = loc.refine(frame, coarse)
            times[name].append(time.perf_counter() - t0)
            iterations[name].append(int(out["iterations"]))
            estimates[name][frame.name] = np.asarray(out["cam_from_world"])
            if name in MAP_FRAME:
                estimates[MAP_FRAME[name]][frame.name] = np.asarray(out["map_frame_cam_from_world"])
        print(f"{k + 1}/{len(frames)} {frame.name} coarse={coarse.status}", flush=True)
    results = {name: evaluate(est, truth) for name, est in estimates.items()}
    print(markdown_table(results))
    medians = {name: float(np.median(v)) for name, v in times.items() if v}
    print("median seconds:", json.dumps({k: round(v, 4) for k, v in medians.items()}))
    print("median iterations:", {k: float(np.median(v)) for k, v in iterations.items() if v})
    if args.json:
        out = {name: r.to_dict() for name, r in results.items()} | {"median_seconds": medians}
        write_json(args.json, out)


if __name__ == "__main__":
    main()
