"""Measure `logs map` on the shared real data (not a test): wall time, iterations/s, Gaussian count, PSNR.

python scripts/bench_mapping.py redkitchen-50 redkitchen-10 redkitchen-10-rgb fern [--iterations N]
    [--downscale S] [--out DIR]

redkitchen-10-rgb maps (and, through the map's dataset path, localizes) a copy of redkitchen without its depth
images (symbolic links to the colour images, poses and intrinsics under OUT/7scenes-redkitchen-rgb): the
RGB-only case, with the multi-view-stereo prior.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from logs.mapping import MapConfig, build_map

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
CASES = {
    # 50 mapping frames: index multiple of 20 (the flat reader's default split); queries: the other 50.
    "redkitchen-50": (DATA / "7scenes-redkitchen", "7scenes", {}, "sensor"),
    # Few-shot: frames 0, 100, ..., 900 (every 5th of the 50); queries: the same 50 (index 10 mod 20).
    "redkitchen-10": (DATA / "7scenes-redkitchen", "7scenes", {"train_every": 5}, "sensor"),
    # The same without any depth (map and queries RGB only): the MVS prior.
    "redkitchen-10-rgb": (DATA / "7scenes-redkitchen", "7scenes", {"train_every": 5}, "mvs"),
    # LLFF few-shot: one image in five maps; queries are the rest (no depth: the default MVS prior).
    "fern": (DATA / "llff-fern", "llff", {"train_every": 5}, "mvs"),
}


def rgb_only(src: Path, dst: Path) -> Path:
    """``dst`` holding links to every file of the 7-Scenes folder ``src`` except its depth images."""
    dst.mkdir(parents=True, exist_ok=True)
    for path in src.iterdir():
        link = dst / path.name
        if not path.name.endswith(".depth.png") and not link.exists():
            link.symlink_to(path.resolve())
    return dst


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("cases", nargs="+", choices=sorted(CASES))
    parser.add_argument("--iterations", type=int, default=3000)
    parser.add_argument("--downscale", type=float, default=2.0)
    parser.add_argument("--out", type=Path, default=Path("/tmp/logs-bench-maps"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for case in args.cases:
        path, fmt, split, depth = CASES[case]
        if case.endswith("-rgb"):
            path = rgb_only(path, args.out / f"{path.name}-rgb")
        downscale = 1.0 if fmt == "llff" else args.downscale  # fern images_8 are already 504x378
        config = MapConfig(iterations=args.iterations, downscale=downscale, depth=depth)
        start = time.perf_counter()
        info = build_map(path, fmt, args.out / case, config, split=split, dataset_options={})
        wall = time.perf_counter() - start
        row = {
            "case": case,
            "wall_s": round(wall, 1),
            "train_s": round(info.timings["train"], 1),
            "sfm_s": round(info.timings["sfm"], 1),
            "iterations": info.training["iterations"],
            "it_per_s": round(info.training["iterations_per_second"], 2),
            "gaussians": info.stats["num_gaussians"],
            "sfm_points": info.stats["num_sfm_points"],
            "psnr_mapping": round(info.quality["psnr_mapping"], 2),
            "psnr_mapping_initial": round(info.quality["psnr_mapping_initial"], 2),
            "psnr_queries_at_gt": round(info.quality.get("psnr_queries_at_gt", float("nan")), 2),
            "resolution": f"{info.mapping[0].intrinsics.width}x{info.mapping[0].intrinsics.height} / {downscale}",
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
