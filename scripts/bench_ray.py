"""Throughput of batch localization on one machine against Ray actors (not a test), side by side in one run:
the single-machine path (`localize_all`, the core's default thread count), then `localize_on_ray` on a fresh
local Ray instance per configuration (workers x CPUs each, e.g. 1x2, 1x1, 2x1), on the same map and queries.

    python scripts/bench_ray.py MAP_DIR DATASET --format 7scenes [--limit 20] [--configs 1x2,1x1,2x1]
        [--ray-cpus 2] [--json OUT.json]

Per configuration: start-up (Ray start, then until the first worker has loaded the map; for the single-machine
path the map load), the batch (first query to last result), queries per second over the batch and end to end,
the sum of the per-query times (`timings.total` of the records), and the overhead per query: the worker
time not spent in `Localizer.localize_frame` ((workers x batch - sum of per-query times) / queries). The load
average is printed before and after each configuration: on a shared machine the absolute numbers are under
that load.
Every configuration's poses are compared with the single-machine run's.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from logs.distributed import RayOptions, connect, localize_on_ray
from logs.fileio import write_json
from logs.localize import LocalizeConfig, Localizer, ResultWriter, localize_all, query_frames_from_dataset
from logs.poses import read_poses


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def run_single(map_dir: Path, frames: list, out: Path) -> dict:
    load_before = load()
    t0 = time.perf_counter()
    localizer = Localizer(map_dir, LocalizeConfig())
    startup = time.perf_counter() - t0
    writer = ResultWriter(
        out / "poses.txt", out / "diag.json", localizer.settings(), [f.name for f in frames]
    )
    t1 = time.perf_counter()
    localize_all(localizer, frames, writer)
    batch = time.perf_counter() - t1
    records = writer.sorted_records()
    return {
        "config": "single machine",
        "workers": 1,
        "startup_s": startup,
        "batch_s": batch,
        "end_to_end_s": time.perf_counter() - t0,
        "per_query_sum_s": sum(r["timings"]["total"] for r in records),
        "queries": len(records),
        "load_before": load_before,
        "load_after": load(),
    }


def run_ray(map_dir: Path, frames: list, out: Path, workers: int, cpus: int, ray_cpus: int) -> dict:
    load_before = load()
    t0 = time.perf_counter()
    localizer = Localizer(map_dir, LocalizeConfig())  # the driver's: settings, as `logs localize` has it
    writer = ResultWriter(
        out / "poses.txt", out / "diag.json", localizer.settings(), [f.name for f in frames]
    )
    with connect("local", num_cpus=ray_cpus):
        ray_started = time.perf_counter() - t0
        stats = localize_on_ray(
            frames,
            localizer.config,
            writer,
            map_dir,
            RayOptions(workers=workers, cpus_per_worker=cpus, files="shared"),
        )
    records = writer.sorted_records()
    return {
        "config": f"ray {workers} worker(s) x {cpus} CPU",
        "workers": workers,
        "threads": stats.threads,
        "ray_start_s": ray_started,
        "startup_s": ray_started + stats.startup_s,
        "batch_s": stats.wall_s - stats.startup_s,
        "end_to_end_s": time.perf_counter() - t0,
        "per_query_sum_s": sum(r["timings"]["total"] for r in records),
        "queries": len(records),
        "load_before": load_before,
        "load_after": load(),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--format", default="7scenes")
    parser.add_argument("--limit", type=int, default=20)
    parser.add_argument("--configs", default="1x2,1x1,2x1", help="WORKERSxCPUS, comma-separated")
    parser.add_argument("--ray-cpus", type=int, default=os.cpu_count(), help="CPUs of the local Ray instance")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    info = Localizer(args.map_dir, LocalizeConfig(refine=False)).info
    frames = query_frames_from_dataset(args.dataset, args.format, None, info)[: args.limit]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        base = Path(tmp) / "single"
        base.mkdir()
        rows.append(run_single(args.map_dir, frames, base))
        reference = read_poses(base / "poses.txt")
        for config in args.configs.split(","):
            workers, cpus = (int(v) for v in config.split("x"))
            out = Path(tmp) / config
            out.mkdir()
            row = run_ray(args.map_dir, frames, out, workers, cpus, args.ray_cpus)
            poses = read_poses(out / "poses.txt")
            assert sorted(poses) == sorted(reference), config
            row["max_pose_difference"] = max(float(np.max(np.abs(poses[n] - reference[n]))) for n in poses)
            rows.append(row)
    for row in rows:
        n, batch = row["queries"], row["batch_s"]
        row["queries_per_s_batch"] = n / batch
        row["queries_per_s_end_to_end"] = n / row["end_to_end_s"]
        row["overhead_per_query_s"] = (row["workers"] * batch - row["per_query_sum_s"]) / n
    print(f"{len(frames)} queries of {args.dataset} on {args.map_dir}, {os.cpu_count()} cores")
    print(
        "| configuration | start-up (s) | batch (s) | q/s (batch) | q/s (end to end) | Σ per-query (s) | "
        "overhead / query (s) | load before → after |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for row in rows:
        print(
            f"| {row['config']} | {row['startup_s']:.1f} | {row['batch_s']:.1f} "
            f"| {row['queries_per_s_batch']:.3f} | {row['queries_per_s_end_to_end']:.3f} "
            f"| {row['per_query_sum_s']:.1f} "
            f"| {row['overhead_per_query_s']:.3f} | {row['load_before']} → {row['load_after']} |"
        )
    if args.json:
        write_json(args.json, rows)


if __name__ == "__main__":
    main()
