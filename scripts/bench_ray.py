"""Throughput of batch localization on one machine against Ray actors (not a test), side by side in one run:
the single-machine path (`localize_all`, the core's default thread count), then `localize_on_ray` on a fresh
local Ray instance per configuration (workers x CPUs each, e.g. 1x2, 1x1, 2x1), on the same map and queries.

    python scripts/bench_ray.py MAP_DIR DATASET --format 7scenes [--limit 20] [--configs 1x2,1x1,2x1]
        [--ray-cpus 2] [--rounds R] [--json OUT.json]

Per configuration: start-up (the driver's map load and Ray start, then until the first worker has loaded the
map; for the single-machine path its map load), the batch (first query to last result), queries per second over the batch and end to end,
the sum of the per-query times (`timings.total` of the records), and the overhead per query: the worker
time not spent in `Localizer.localize_frame` ((workers x batch - sum of per-query times) / queries). The load
average (1 minute) is printed before and after each configuration: on a shared machine the absolute numbers
are under that load. ``--rounds R`` runs the whole sequence R times, interleaved, and prints the medians over
the rounds (``--json`` keeps every run).
``--single-threads 2,1`` runs the single-machine path at each thread count (`_core.set_num_threads`). Ray's
workers run at niceness ``RAY_worker_niceness`` (Ray's default 15: on a machine shared with other jobs they
get less CPU than the single-machine path; set it to 0 in the environment for a like-for-like run).
Every configuration's poses are compared with the single-machine run's: the largest difference of a pose-matrix
entry (it must be at most 1e-9; the script stops otherwise) and whether the pose file is byte-identical.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from logs import _core
from logs.distributed import RayOptions, connect, localize_on_ray
from logs.fileio import write_json
from logs.localize import LocalizeConfig, Localizer, ResultWriter, localize_all, query_frames_from_dataset
from logs.poses import read_poses

POSE_TOLERANCE = 1e-9


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def run_single(map_dir: Path, frames: list, out: Path, threads: int | None) -> dict:
    load_before = load()
    previous = _core.set_num_threads(threads) if threads is not None else None
    try:
        t0 = time.perf_counter()
        localizer = Localizer(map_dir, LocalizeConfig())
        startup = time.perf_counter() - t0
        writer = ResultWriter(
            out / "poses.txt", out / "diag.json", localizer.settings(), [f.name for f in frames]
        )
        t1 = time.perf_counter()
        localize_all(localizer, frames, writer)
        batch = time.perf_counter() - t1
        used = _core.num_threads()
    finally:
        if threads is not None:
            _core.set_num_threads(previous)
    records = writer.sorted_records()
    return {
        "config": f"single machine, {used} thread(s)",
        "workers": 1,
        "startup_s": startup,
        "batch_s": batch,
        "end_to_end_s": time.perf_counter() - t0,
        "per_query_sum_s": sum(r.timings["total"] for r in records),
        "median_query_s": statistics.median(r.timings["total"] for r in records),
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
        "per_query_sum_s": sum(r.timings["total"] for r in records),
        "median_query_s": statistics.median(r.timings["total"] for r in records),
        "queries": len(records),
        "load_before": load_before,
        "load_after": load(),
    }


def pose_difference(rows: list[dict]) -> str:
    if any("max_pose_difference" not in r for r in rows):
        return "(reference)" if len(rows) == 1 else f"(reference), {pose_difference(rows[1:])}"
    same = ", file identical" if all(r["pose_file_identical"] for r in rows) else ""
    return f"{max(r['max_pose_difference'] for r in rows):.1e}{same}"


def compare(row: dict, out: Path, base: Path, reference: dict) -> None:
    poses = read_poses(out / "poses.txt")
    if sorted(poses) != sorted(reference):
        raise SystemExit(f"{row['config']}: other queries in the pose file than the single-machine run's")
    row["max_pose_difference"] = max(float(np.max(np.abs(poses[n] - reference[n]))) for n in poses)
    if not row["max_pose_difference"] <= POSE_TOLERANCE:
        raise SystemExit(
            f"{row['config']}: poses differ from the single-machine run's by {row['max_pose_difference']}"
        )
    row["pose_file_identical"] = (out / "poses.txt").read_bytes() == (base / "poses.txt").read_bytes()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--format", default="7scenes")
    parser.add_argument("--limit", type=int, default=20)
    parser.add_argument("--configs", default="1x2,1x1,2x1", help="WORKERSxCPUS, comma-separated")
    parser.add_argument("--ray-cpus", type=int, default=os.cpu_count(), help="CPUs of the local Ray instance")
    parser.add_argument(
        "--rounds", type=int, default=1, help="run every configuration this many times, interleaved (medians)"
    )
    parser.add_argument(
        "--single-threads",
        default="default",
        help="thread counts of the single-machine runs, comma-separated (`default`: the core's own)",
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    info = Localizer(args.map_dir, LocalizeConfig(refine=False)).info
    frames = query_frames_from_dataset(args.dataset, args.format, None, info)[: args.limit]
    configs = [tuple(int(v) for v in c.split("x")) for c in args.configs.split(",")]
    single_threads = [None if t == "default" else int(t) for t in args.single_threads.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        reference_dir = None
        reference: dict = {}
        for round_ in range(args.rounds):
            for threads in single_threads:
                base = Path(tmp) / f"single-{threads}-{round_}"
                base.mkdir()
                row = run_single(args.map_dir, frames, base, threads)
                if reference_dir is None:
                    reference_dir, reference = base, read_poses(base / "poses.txt")
                else:
                    compare(row, base, reference_dir, reference)
                rows.append({**row, "round": round_})
            for workers, cpus in configs:
                out = Path(tmp) / f"{workers}x{cpus}-{round_}"
                out.mkdir()
                row = run_ray(args.map_dir, frames, out, workers, cpus, args.ray_cpus)
                compare(row, out, reference_dir, reference)
                rows.append({**row, "round": round_})
            print(f"round {round_ + 1} of {args.rounds} done, load {load()}", flush=True)
    for row in rows:
        n, batch = row["queries"], row["batch_s"]
        row["queries_per_s_batch"] = n / batch
        row["queries_per_s_end_to_end"] = n / row["end_to_end_s"]
        row["overhead_per_query_s"] = (row["workers"] * batch - row["per_query_sum_s"]) / n
    print(
        f"{len(frames)} queries of {args.dataset} on {args.map_dir}, {os.cpu_count()} cores, "
        f"{args.rounds} round(s) (medians over the rounds), Ray worker niceness "
        f"{os.environ.get('RAY_worker_niceness', '15 (Ray default)')}"
    )
    print(
        "| configuration | start-up (s) | batch (s) | q/s (batch) | q/s (end to end) | Σ per-query (s) | "
        "median query (s) | overhead / query (s) | max pose difference | load before → after |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for config in dict.fromkeys(r["config"] for r in rows):
        group = [r for r in rows if r["config"] == config]

        def med(key: str, group: list[dict] = group) -> float:
            return statistics.median(r[key] for r in group)

        loads = f"{min(r['load_before'][0] for r in group)}–{max(r['load_before'][0] for r in group)}"
        loads += f" → {min(r['load_after'][0] for r in group)}–{max(r['load_after'][0] for r in group)}"
        print(
            f"| {config} | {med('startup_s'):.1f} | {med('batch_s'):.1f} "
            f"| {med('queries_per_s_batch'):.3f} | {med('queries_per_s_end_to_end'):.3f} "
            f"| {med('per_query_sum_s'):.1f} | {med('median_query_s'):.2f} "
            f"| {med('overhead_per_query_s'):.3f} | {pose_difference(group)} | {loads} |"
        )
    if args.json:
        write_json(args.json, rows)


if __name__ == "__main__":
    main()
