"""An ablation of mapping settings (not a test): one map per variant, then PnP + Gauss-Newton on the VALIDATION
half of the queries only (`bench_localize.query_half`), so settings are chosen without looking at the report
half. One JSON line per variant; the report half is measured afterwards with the chosen settings only.

    python scripts/ablate_mapping.py redkitchen-10 --out /work/maps/ablate \\
        --variant base: --variant dense4:init_stride=4 --variant dense4-6k:init_stride=4,iterations=6000

Besides PnP and Gauss-Newton from it, "GN from truth" is Gauss-Newton started at each query's true pose: its
drift is the map's own error between its views.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
from bench_localize import query_half
from bench_mapping import CASES, rgb_only

from logs.evaluate import evaluate
from logs.features import read_grey
from logs.localize import LocalizeConfig, Localizer, query_frames_from_dataset
from logs.mapping import FORMAT_PRESETS, MapConfig, build_map


def parse_variant(text: str, base: MapConfig) -> tuple[str, MapConfig]:
    name, _, settings = text.partition(":")
    types = {f.name: f.type for f in fields(MapConfig)}
    changes: dict = {}
    for item in filter(None, settings.split(",")):
        key, _, value = item.partition("=")
        kind = types[key]
        changes[key] = value if "str" in str(kind) else (float(value) if "float" in str(kind) else int(value))
    return name, replace(base, **changes)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("case", choices=sorted(CASES))
    parser.add_argument("--variant", action="append", required=True, help="name:key=value,key=value")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--half", default="validation", choices=("validation", "report", "all"))
    parser.add_argument("--depth", action="store_true", help="refine with the query depth too (RGB-D)")
    parser.add_argument(
        "--refine-downscale", type=float, default=None, help="refinement resolution (default: the map's)"
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    path, fmt, split, depth = CASES[args.case]
    if args.case.endswith("-rgb"):  # as bench_mapping: a copy of the folder without its depth images
        path = rgb_only(path, args.out / f"{path.name}-rgb")
    base = replace(FORMAT_PRESETS[fmt], depth=depth)
    for text in args.variant:
        name, config = parse_variant(text, base)
        map_dir = args.out / f"{args.case}-{name}"
        t0 = time.perf_counter()
        if not (map_dir / "map.json").is_file():
            build_map(path, fmt, map_dir, config, split=split, dataset_options={})
        map_seconds = time.perf_counter() - t0
        variants = {"GN": LocalizeConfig(downscale=args.refine_downscale)}
        if args.depth:
            variants["GN RGB-D"] = LocalizeConfig(use_depth=True, downscale=args.refine_downscale)
        localizers = {k: Localizer(map_dir, v) for k, v in variants.items()}
        base_loc = next(iter(localizers.values()))
        frames = query_frames_from_dataset(path, fmt, None, base_loc.info)
        frames = [f for i, f in enumerate(frames) if args.half == "all" or query_half(f.name, i) == args.half]
        truth = {f.name: f.cam_from_world for f in frames}
        # "GN from truth": Gauss-Newton started at the query's true pose. How far it drifts measures the map
        # itself between its views (a perfect map keeps the true pose), apart from the coarse stage.
        # "..., map frame": before the alignment to the mapping poses.
        estimates: dict[str, dict] = {"PnP": {}, **{k: {} for k in variants}}
        estimates |= {"GN from truth": {}, "GN from truth, map frame": {}}
        for frame in frames:
            coarse = base_loc.coarse.localize(read_grey(frame.image_path), frame.intrinsics)
            estimates["PnP"][frame.name] = coarse.cam_from_world
            for key, loc in localizers.items():
                pose = np.asarray(loc.refine(frame, coarse)["cam_from_world"]) if coarse.ok else None
                estimates[key][frame.name] = pose
            at_truth = replace(coarse, cam_from_world=truth[frame.name])
            at_truth_out = base_loc.refine(frame, at_truth)
            estimates["GN from truth"][frame.name] = np.asarray(at_truth_out["cam_from_world"])
            estimates["GN from truth, map frame"][frame.name] = np.asarray(
                at_truth_out["map_frame_cam_from_world"]
            )
        row = {"variant": name, "settings": text, "map_s": round(map_seconds, 1), "half": args.half}
        row["refine_downscale"] = base_loc.downscale
        info = base_loc.info
        row |= {
            "gaussians": info.stats["num_gaussians"],
            "psnr_queries_at_gt": round(info.quality.get("psnr_queries_at_gt", float("nan")), 2),
        }
        for key, est in estimates.items():
            r = evaluate(est, truth)
            row[key] = {
                "t_cm": round(100 * r.median_translation_m, 2),
                "r_deg": round(r.median_rotation_deg, 2),
                "recall_2cm": round(100 * r.recall["2cm_2deg"], 1) if "2cm_2deg" in r.recall else None,
                "recall_5cm": round(100 * r.recall["5cm_5deg"], 1) if "5cm_5deg" in r.recall else None,
                "failed": r.num_failed,
            }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
