"""`logs demo`: the whole pipeline — map, localize, eval, report — on a built-in synthetic scene.

A textured room with exact ground truth is rendered by the core (`logs.synthetic`) into a small dataset
(flat 7-Scenes layout, RGB-D, 320×240); `logs map` builds a Gaussian map from the mapping frames; every query
frame is localized by PnP alone and with both refiners; the poses are evaluated against the ground truth and a
static HTML report (error CDFs, per-query errors, overlays of query and render) is written. Nothing is
downloaded; it takes a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from logs.datasets import load_dataset, select_split
from logs.diagnostics import DiagnosticsRecord, write_diagnostics
from logs.errors import InputError
from logs.evaluate import EvalResult, evaluate, metrics_table
from logs.fileio import OutputDir
from logs.localize import LocalizeConfig, Localizer, localize_all
from logs.mapdir import Map
from logs.mapping import MapConfig, build_map
from logs.options import int_in, positive_int
from logs.poses import write_poses
from logs.report import OverlaySource, write_report
from logs.synthetic import write_dataset

MAX_MAPPING = 40  # the room's trajectory is sampled for at most this many mapping views
METHODS = {
    "PnP": LocalizeConfig(refine=False),
    "Adam": LocalizeConfig(refiner="adam"),
    "Gauss-Newton": LocalizeConfig(),
}


def run_demo(out: Path, *, num_mapping: int = 10, iterations: int = 1500) -> dict[str, EvalResult]:
    """The demo into ``out``: absent, an empty folder, or the folder of an earlier demo (nothing else)."""
    if not 2 <= num_mapping <= MAX_MAPPING:
        raise InputError(f"--mapping-images must be from 2 to {MAX_MAPPING}, got {num_mapping}")
    if iterations < 1:
        raise InputError(f"--iterations must be >= 1, got {iterations}")
    out = OutputDir(out, "demo").open_in_place()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    print(f"[1/4] rendering the synthetic dataset into {out / 'dataset'}")
    intr = write_dataset(out / "dataset", num_mapping=num_mapping)
    options = {"intrinsics": [intr.fx, intr.fy, intr.cx, intr.cy]}
    timings["dataset"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    print(f"[2/4] mapping ({num_mapping} RGB-D images, {iterations} iterations)")
    config = MapConfig(iterations=iterations, downscale=1.0, depth="sensor", pseudo_views_per_pair=2)
    info = build_map(out / "dataset", "7scenes", out / "map", config, split={}, dataset_options=options)
    timings["map"] = time.perf_counter() - t0

    dataset = load_dataset(out / "dataset", "7scenes", **options)
    _, queries = select_split(dataset)
    ground_truth = {f.name: f.cam_from_world for f in queries}
    results: dict[str, EvalResult] = {}
    diagnostics: dict[str, list[DiagnosticsRecord]] = {}
    print(f"[3/4] localizing {len(queries)} queries: PnP, then refined by Adam and by Gauss-Newton")
    for method, loc_config in METHODS.items():
        t0 = time.perf_counter()
        located = localize_all(Localizer(out / "map", loc_config), queries)
        timings[f"localize {method}"] = time.perf_counter() - t0
        estimates = {r.name: r.cam_from_world for r in located}
        results[method] = evaluate(estimates, ground_truth)
        slug = method.lower().replace("-", "_")
        write_poses(out / f"poses_{slug}.txt", {n: p for n, p in estimates.items() if p is not None})
        diagnostics[method] = [r.record() for r in located]
        write_diagnostics(out / f"diagnostics_{slug}.json", {"demo": method}, diagnostics[method])

    print("[4/4] writing the report")
    t0 = time.perf_counter()
    table = metrics_table(results)
    best = diagnostics["Gauss-Newton"]
    by_name = {f.name: f for f in queries}
    overlay_sources = {
        r.name: OverlaySource(by_name[r.name].image_path, by_name[r.name].intrinsics, r.cam_from_world)
        for r in best
        if r.cam_from_world is not None
    }
    files = write_report(
        out / "report",
        results,
        summary=[table],
        gaussians=Map.load(out / "map").gaussians,
        overlay_sources=overlay_sources,
        overlay_method="Gauss-Newton",
        notes=[
            f"Synthetic textured room, {num_mapping} mapping and {len(queries)} query RGB-D frames at "
            f"{intr.width}x{intr.height}; map: {info.stats['num_gaussians']} Gaussians, "
            f"PSNR {info.quality['psnr_mapping']:.2f} dB on the mapping views, "
            f"{info.quality.get('psnr_queries_at_gt', float('nan')):.2f} dB on the queries at their true poses.",
            "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()),
        ],
        title="logs demo: synthetic room",
    )
    timings["report"] = time.perf_counter() - t0
    print()
    print(table.markdown())
    print("time (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    print(f"report: {Path(files.index).resolve()}")
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("logs-demo"), help="output folder (default ./logs-demo)"
    )
    parser.add_argument(
        "--mapping-images", type=int_in(2, MAX_MAPPING), default=10, help="mapping views of the room (10)"
    )
    parser.add_argument("--iterations", type=positive_int, default=1500, help="training iterations (1500)")


def run(args: argparse.Namespace) -> int:
    run_demo(args.out, num_mapping=args.mapping_images, iterations=args.iterations)
    return 0
