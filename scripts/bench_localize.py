"""Measure localization on a map (not a test): PnP, then Gauss-Newton (and optionally Adam, RGB-D) refinement
from the same coarse pose per query, with the median time of each stage and how often each coarse path was
taken; metrics on the validation half of the queries, the report half, and all of them (`query_half`).

    python scripts/bench_localize.py MAP_DIR [--refiners gauss-newton,adam] [--depth] [--coarse default,retrieval]
        [--limit N] [--json OUT.json]

Settings are chosen on the validation half and reported on the report half (docs/benchmarks.md says which).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from logs import _core
from logs.coarse import CoarseConfig
from logs.evaluate import evaluate, markdown_table
from logs.features import SiftConfig, read_grey, single_threaded_blas
from logs.fileio import write_json
from logs.localize import LocalizeConfig, Localizer, query_frames_from_dataset

COARSE = {
    "default": CoarseConfig(),
    # The global-descriptor path on every map (what small maps used before the exhaustive ranking).
    "retrieval": replace(CoarseConfig(), exhaustive_max_images=0),
    # The coarse stage before 2026-12-18: COLMAP's default SIFT (the query doubled first: 4x the pixels) and
    # the second opinion.
    "octave-1": replace(CoarseConfig(), sift=SiftConfig(), second_opinion=True),
}
REFINERS = {"gauss-newton": "GN", "adam": "Adam"}


def query_half(name: str, position: int) -> str:
    """ "validation" or "report": 7-Scenes frames 10 mod 40 / 30 mod 40 (the flat redkitchen queries are 10 mod
    20), other datasets by the parity of the query's position."""
    match = re.search(r"frame-(\d+)$", name)
    if match:
        return "validation" if int(match.group(1)) % 40 == 10 else "report"
    return "validation" if position % 2 == 0 else "report"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("--refiners", default="gauss-newton", help="comma-separated: gauss-newton,adam")
    parser.add_argument("--depth", action="store_true", help="also refine with the query depth (RGB-D)")
    parser.add_argument("--coarse", default="default", help=f"comma-separated among {', '.join(COARSE)}")
    parser.add_argument(
        "--lambda-geo",
        default="",
        help="comma-separated weights of the depth residual to try with --depth (default: the preset's only)",
    )
    parser.add_argument(
        "--refine-variant",
        action="append",
        default=[],
        help="NAME:key=value,... another refinement (RGB; RGB-D with depth=1) with these RefineOptions "
        "settings (repeatable)",
    )
    parser.add_argument("--no-align", action="store_true", help="report the map-frame poses too")
    parser.add_argument("--limit", type=int)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--poses-json", type=Path, help="write every variant's cam_from_world per query here")
    args = parser.parse_args()
    variants: dict[str, tuple[str, LocalizeConfig]] = {}
    for coarse_name in args.coarse.split(","):
        tag = "" if coarse_name == "default" else f" [{coarse_name}]"
        coarse = COARSE[coarse_name]
        variants[f"PnP{tag}"] = (coarse_name, LocalizeConfig(refine=False, coarse=coarse))
        for refiner in args.refiners.split(","):
            label = REFINERS[refiner]
            variants[f"{label} RGB{tag}"] = (coarse_name, LocalizeConfig(refiner=refiner, coarse=coarse))
            if args.depth:
                variants[f"{label} RGB-D{tag}"] = (
                    coarse_name,
                    LocalizeConfig(refiner=refiner, use_depth=True, coarse=coarse),
                )
                # The same without the ICP of the query's depth (logs.depth_icp): the photometric pose alone.
                variants[f"{label} RGB-D no ICP{tag}"] = (
                    coarse_name,
                    LocalizeConfig(refiner=refiner, use_depth=True, depth_icp=False, coarse=coarse),
                )
            # Further refinements from the same PnP pose, each with some RefineOptions settings changed.
            changed: list[tuple[str, bool, dict]] = []
            for text in args.refine_variant:
                name, _, settings = text.partition(":")
                kv = dict(item.split("=") for item in filter(None, settings.split(",")))
                with_depth = kv.pop("depth", "0") == "1"  # `depth=1`: an RGB-D refinement (needs --depth)
                changed.append(
                    (
                        f"{'RGB-D' if with_depth else 'RGB'} {name}",
                        with_depth,
                        {k: int(v) if v.isdigit() else float(v) for k, v in kv.items()},
                    )
                )
            if args.depth:
                for weight in filter(None, args.lambda_geo.split(",")):
                    changed.append((f"RGB-D λ{weight}", True, {"lambda_geo": float(weight)}))
            for name, use_depth, settings in changed:
                options = _core.RefineOptions(optimizer=refiner, **settings)
                variants[f"{label} {name}{tag}"] = (
                    coarse_name,
                    LocalizeConfig(
                        refiner=refiner, use_depth=use_depth, coarse=coarse, refine_options=options
                    ),
                )
    localizers = {name: Localizer(args.map_dir, cfg) for name, (_, cfg) in variants.items()}
    base = next(iter(localizers.values()))
    frames = query_frames_from_dataset(
        Path(base.info.dataset_path), base.info.dataset_format, None, base.info
    )
    frames = frames[: args.limit]
    halves = {f.name: query_half(f.name, i) for i, f in enumerate(frames)}
    truth = {f.name: f.cam_from_world for f in frames}
    estimates: dict[str, dict] = {name: {} for name in variants}
    times: dict[str, list[float]] = {}
    iterations: dict[str, list[int]] = {}
    paths: dict[str, Counter] = {c: Counter() for c in args.coarse.split(",")}
    # numpy's BLAS on one thread, as `logs localize` runs every query (`Localizer.localize_frame`).
    with single_threaded_blas():
        for k, frame in enumerate(frames):
            coarse_results = {}
            for coarse_name in paths:
                loc = next(
                    localizers[n] for n, (c, cfg) in variants.items() if c == coarse_name and not cfg.refine
                )
                t0 = time.perf_counter()
                coarse_results[coarse_name] = loc.coarse.localize(
                    read_grey(frame.image_path), frame.intrinsics
                )
                times.setdefault(f"coarse [{coarse_name}]", []).append(time.perf_counter() - t0)
                for stage, seconds in coarse_results[coarse_name].timings.items():
                    times.setdefault(f"coarse {stage} [{coarse_name}]", []).append(seconds)
                paths[coarse_name][coarse_results[coarse_name].path or "failed"] += 1
            for name, loc in localizers.items():
                coarse = coarse_results[variants[name][0]]
                if not coarse.ok:
                    estimates[name][frame.name] = None
                    continue
                if not loc.config.refine:
                    estimates[name][frame.name] = coarse.cam_from_world
                    continue
                t0 = time.perf_counter()
                out = loc.refine(frame, coarse)
                times.setdefault(name, []).append(time.perf_counter() - t0)
                # One query end to end: its coarse stage and this refinement.
                times.setdefault(f"{name} end to end", []).append(
                    times[f"coarse [{variants[name][0]}]"][-1] + times[name][-1]
                )
                iterations.setdefault(name, []).append(int(out["iterations"]))
                estimates[name][frame.name] = np.asarray(out["cam_from_world"])
                if args.no_align:
                    estimates.setdefault(f"{name}, map frame", {})[frame.name] = np.asarray(
                        out["map_frame_cam_from_world"]
                    )
            print(
                f"{k + 1}/{len(frames)} {frame.name} "
                + " ".join(f"{c}={r.path or r.reason}" for c, r in coarse_results.items()),
                flush=True,
            )
    out: dict = {"halves": dict(Counter(halves.values()))}
    for half in ("validation", "report", "all"):
        names = [n for n in truth if half == "all" or halves[n] == half]
        subset = {n: truth[n] for n in names}
        results = {name: evaluate({n: est.get(n) for n in names}, subset) for name, est in estimates.items()}
        print(f"\n## {half} ({len(names)} queries)\n")
        print(markdown_table(results))
        out[half] = {name: r.to_dict() for name, r in results.items()}
    medians = {name: float(np.median(v)) for name, v in times.items() if v}
    print("median seconds:", json.dumps({k: round(v, 4) for k, v in medians.items()}))
    print("median iterations:", {k: float(np.median(v)) for k, v in iterations.items() if v})
    print("coarse paths:", {c: dict(v) for c, v in paths.items()})
    if args.json:
        out |= {"median_seconds": medians, "coarse_paths": {c: dict(v) for c, v in paths.items()}}
        write_json(args.json, out)
    if args.poses_json:
        poses = {
            name: {n: None if p is None else np.asarray(p).tolist() for n, p in est.items()}
            for name, est in estimates.items()
        }
        write_json(args.poses_json, poses)


if __name__ == "__main__":
    main()
