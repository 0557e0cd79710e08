"""Time the renderer, its backward passes and one iteration of each pose refiner through the Python API.

Usage: ``python -m logs bench (--ply FILE | --synthetic N) --width W --height H --fx F [--fy FY --cx CX
--cy CY] [--pose "qw qx qy qz tx ty tz"] [--sh-degree D] [--threads T] [--runs K] [--json OUT]``

Contract:
- The scene is a Gaussian PLY (reference 3DGS layout) or the fixed-seed synthetic scene of the Rust
  benchmarks (``--synthetic N``: N Gaussians filling the camera's view frustum between depths 2 and 6,
  `_core.synthetic_frustum`, seed 42), seen by the pinhole camera ``--fx`` (``--fy`` defaults to fx, ``--cx``
  / ``--cy`` to the image centre) at ``--pose`` (cam_from_world as in a pose-file line; default identity).
  ``--sh-degree D`` is the synthetic scene's SH degree (default 3); for a PLY it evaluates only the
  coefficients up to D (default: all the file has).
- Cases, each timed as the median of ``--runs`` runs (default 10) after one warm-up run:
  ``forward_ms`` = `_core.render` and reading its colour, depth and occupancy; ``backward_ms`` = forward +
  `RenderResult.backward` (every Gaussian-parameter gradient and the pose gradient); ``pose_backward_ms`` =
  forward + `RenderResult.backward_pose`; the cotangents are fixed-seed noise on colour (±1) and depth (±0.1).
  ``refine_iteration_ms`` = per refiner ("gauss-newton", "adam"), one iteration of `_core.refine_pose` at
  full resolution (one pyramid level) against the image rendered at the pose, from 2 cm / 1° away:
  the median over runs of (time of a call with 6 iterations − time of a call with 3) / the difference of the
  iterations they ran. Both calls pay the same fixed costs: the level's setup, the first render, and
  Gauss-Newton's covariance, which reuses the last step's normal equations. A call with no iteration pays
  for the covariance's own Jacobian pass, so a difference against it would undercount Gauss-Newton by that
  pass. JSON null when the refiner had nothing to optimise (too little of the image covered).
- ``--threads T`` runs the core on T threads (`_core.set_num_threads`; restored afterwards); the default is
  the core's current count. Results do not depend on it, only the times do.
- Prints a table; ``--json OUT`` also writes the numbers with the settings (scene, N, size, intrinsics,
  pose, SH degree, threads, runs), atomically. Bad input exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from logs import _core
from logs.errors import InputError
from logs.fileio import RENDER_BYTES_PER_PIXEL, check_memory, check_output_file, write_json
from logs.geometry import perturb, pose_to_qt
from logs.rendering import parse_pose

REFINERS = ("gauss-newton", "adam")
REFINE_ITERATIONS = 3
SYNTHETIC_SEED = 42
# The refinement starts this far from the pose the query was rendered at (2 cm, 1°; as benches/refine.rs).
START_OFFSET = np.array([0.6 * 0.02, -0.48 * 0.02, 0.64 * 0.02, *np.radians([0.48, -0.6, 0.64])])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter  # keep the module docstring's layout
    scene = parser.add_mutually_exclusive_group(required=True)
    scene.add_argument("--ply", type=Path, metavar="FILE", help="a Gaussian map in the 3DGS PLY layout")
    scene.add_argument(
        "--synthetic", type=int, metavar="N", help="N fixed-seed Gaussians filling the view frustum"
    )
    parser.add_argument("--width", type=int, required=True, metavar="W", help="image width in pixels")
    parser.add_argument("--height", type=int, required=True, metavar="H", help="image height in pixels")
    parser.add_argument("--fx", type=float, required=True, help="focal length in pixels")
    parser.add_argument("--fy", type=float, help="vertical focal length (default: fx)")
    parser.add_argument("--cx", type=float, help="principal point x (default: W/2)")
    parser.add_argument("--cy", type=float, help="principal point y (default: H/2)")
    parser.add_argument("--pose", metavar='"qw qx qy qz tx ty tz"', help="cam_from_world (default: identity)")
    parser.add_argument("--sh-degree", type=int, metavar="D", help="SH degree (synthetic: 3; PLY: at most D)")
    parser.add_argument("--threads", type=int, metavar="T", help="core threads (default: current)")
    parser.add_argument("--runs", type=int, default=10, metavar="K", help="timed runs per case (10)")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the results as JSON")


def _median_ms(runs: int, fn: Callable[[], Any]) -> float:
    fn()  # warm-up
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def _check(args: argparse.Namespace) -> None:
    if args.synthetic is not None and args.synthetic < 1:
        raise InputError(f"--synthetic must be at least 1 Gaussian, got {args.synthetic}")
    if not (1 <= args.width <= 16384 and 1 <= args.height <= 16384):
        raise InputError(f"--width and --height must be 1..16384, got {args.width}x{args.height}")
    for name in ("fx", "fy"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise InputError(f"--{name} must be positive and finite, got {value}")
    for name in ("cx", "cy"):
        value = getattr(args, name)
        if value is not None and not math.isfinite(value):
            raise InputError(f"--{name} must be finite, got {value}")
    if args.sh_degree is not None and not 0 <= args.sh_degree <= 3:
        raise InputError(f"--sh-degree must be 0..3, got {args.sh_degree}")
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be at least 1, got {args.threads}")
    if args.runs < 1:
        raise InputError(f"--runs must be at least 1, got {args.runs}")
    check_memory(args.width * args.height * RENDER_BYTES_PER_PIXEL, f"a {args.width}x{args.height} render")
    if args.ply is not None and not args.ply.is_file():
        raise FileNotFoundError(f"--ply: file not found: {args.ply}")


def _scene(args: argparse.Namespace, camera: _core.Camera, pose: np.ndarray) -> tuple[_core.Gaussians, str]:
    if args.synthetic is not None:
        degree = 3 if args.sh_degree is None else args.sh_degree
        return _core.synthetic_frustum(args.synthetic, degree, camera, pose, seed=SYNTHETIC_SEED), "synthetic"
    gaussians = _core.Gaussians.load(args.ply)
    if args.sh_degree is not None and args.sh_degree < gaussians.sh_degree:
        k = (args.sh_degree + 1) ** 2
        gaussians = _core.Gaussians(
            gaussians.means,
            gaussians.log_scales,
            gaussians.quats,
            gaussians.raw_opacities,
            np.ascontiguousarray(gaussians.sh[:, :k]),
        )
    return gaussians, str(args.ply)


def _refine_iteration_ms(
    gaussians: _core.Gaussians, camera: _core.Camera, query: np.ndarray, init: np.ndarray, runs: int
) -> dict[str, tuple[float | None, int]]:
    """Per refiner: the median over runs of (time of a call with 2·`REFINE_ITERATIONS` iterations − time of a
    call with `REFINE_ITERATIONS`) / the difference of the iterations they ran, and that difference; (None,
    0) when the refiner had nothing to optimise (an empty mask: too little of the image is covered)."""
    out: dict[str, tuple[float | None, int]] = {}
    for optimizer in REFINERS:

        def call(n: int, optimizer: str = optimizer) -> tuple[float, int]:
            start = time.perf_counter()
            options = _core.RefineOptions(
                optimizer=optimizer, max_iterations=n, pyramid_levels=1, min_step=0.0
            )
            result = _core.refine_pose(gaussians, camera, query, init, options=options)
            return (time.perf_counter() - start) * 1e3, result.iterations

        call(2 * REFINE_ITERATIONS)  # warm-up
        per_iteration, iterations = [], 0
        for _ in range(runs):
            short, short_iterations = call(REFINE_ITERATIONS)
            long, long_iterations = call(2 * REFINE_ITERATIONS)
            iterations = long_iterations - short_iterations
            if iterations > 0:
                per_iteration.append((long - short) / iterations)
        out[optimizer] = (statistics.median(per_iteration), iterations) if per_iteration else (None, 0)
    return out


def run(args: argparse.Namespace) -> int:
    _check(args)
    if args.json is not None:
        check_output_file(args.json, "--json")  # before any work
    pose = np.eye(4) if args.pose is None else parse_pose(args.pose)
    fy = args.fx if args.fy is None else args.fy
    cx = 0.5 * args.width if args.cx is None else args.cx
    cy = 0.5 * args.height if args.cy is None else args.cy
    camera = _core.Camera(args.fx, fy, cx, cy, args.width, args.height)
    gaussians, scene = _scene(args, camera, pose)

    previous = _core.set_num_threads(args.threads) if args.threads is not None else None
    try:
        threads = _core.num_threads()
        rng = np.random.default_rng(7)
        v_color = rng.uniform(-1.0, 1.0, (args.height, args.width, 3)).astype(np.float32)
        v_depth = rng.uniform(-0.1, 0.1, (args.height, args.width)).astype(np.float32)

        def forward() -> _core.RenderResult:
            out = _core.render(gaussians, camera, pose)
            out.color, out.depth, out.occupancy  # noqa: B018 - the images a caller reads
            return out

        first = _core.render(gaussians, camera, pose)
        results: dict[str, Any] = {
            "forward_ms": _median_ms(args.runs, forward),
            "backward_ms": _median_ms(args.runs, lambda: forward().backward(v_color, v_depth)),
            "pose_backward_ms": _median_ms(args.runs, lambda: forward().backward_pose(v_color, v_depth)),
        }
        refine = _refine_iteration_ms(gaussians, camera, first.color, perturb(pose, START_OFFSET), args.runs)
        results["refine_iteration_ms"] = {name: ms for name, (ms, _) in refine.items()}
        results["refine_iterations_timed"] = {name: n for name, (_, n) in refine.items()}
    finally:
        if args.threads is not None:
            _core.set_num_threads(previous)

    qvec, tvec = pose_to_qt(pose)
    results["settings"] = {
        "scene": scene,
        "num_gaussians": len(gaussians),
        "width": args.width,
        "height": args.height,
        "fx": args.fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
        "pose": [float(v) for v in (*qvec, *tvec)],
        "sh_degree": gaussians.sh_degree,
        "threads": threads,
        "runs": args.runs,
        "tile_intersections": first.num_intersections,
    }
    _print_table(results)
    if args.json is not None:
        write_json(args.json, results)
    return 0


def _print_table(results: dict[str, Any]) -> None:
    s = results["settings"]
    print(
        f"{s['scene']}: {s['num_gaussians']} Gaussians (SH {s['sh_degree']}), {s['width']}x{s['height']}, "
        f"fx {s['fx']:g}, {s['threads']} threads, median of {s['runs']} runs"
    )
    rows = [
        ("forward (colour, depth, occupancy)", results["forward_ms"]),
        ("forward + full backward", results["backward_ms"]),
        ("forward + pose-only backward", results["pose_backward_ms"]),
    ]
    rows += [(f"refine iteration, {name}", ms) for name, ms in results["refine_iteration_ms"].items()]
    width = max(len(name) for name, _ in rows)
    for name, ms in rows:
        print(f"  {name:<{width}}  " + ("      n/a (empty mask)" if ms is None else f"{ms:9.2f} ms"))
