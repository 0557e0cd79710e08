"""The pose-recovery protocol of LLFF / Mip-NeRF 360 (METHOD.md §4): refine from perturbed true poses.

For each query image of a map (its `query_names`, e.g. LLFF's test split), the true pose is perturbed by a
seeded tangent of the "small" (δs: 0–0.1 units, 0–20°) or "medium" (δm: 0.1–0.2 units, 20–40°) preset in
NeRF units (the dataset's `nerf_scale`: 0.75 × the smallest near bound = 1), photometric refinement runs from
there (no PnP, no keypoint mask), and success is an error below 0.05 units and 5°. With ``reinit`` (the
default; `logs eval --protocol perturb --no-reinit` turns it off) the start is first re-initialised from SIFT
features matched against renders of the map at it (`logs.reinit`), which widens the basin beyond what
photometric descent reaches alone; the records say whether each query's re-initialisation was accepted.
`recovery_table` runs it for every preset and refiner asked for: the table (`logs.tables.Table`) and JSON of
`logs eval --protocol perturb`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logs import _core
from logs.datasets import load_dataset
from logs.datasets.images import load_color
from logs.errors import InputError
from logs.evaluate import LLFF_SUCCESS_THRESHOLDS, EvalResult, evaluate, success_rate
from logs.geometry import camera_of
from logs.mapdir import Map
from logs.perturb import apply_perturbation, sample_preset
from logs.reinit import ReinitConfig, reinitialize
from logs.tables import Table

DEFAULT_REINIT = ReinitConfig()


@dataclass
class RecoveryRun:
    preset: str
    refiner: str
    result: EvalResult  # errors in NeRF units
    start: EvalResult  # the perturbed starting poses, for reference
    success: float  # fraction of queries under 0.05 units and 5°
    success_start: float
    median_seconds: float
    records: list[dict]


def pose_recovery(
    map_dir: Path,
    *,
    preset: str = "small",
    refiner: str = "gauss-newton",
    seed: int = 0,
    downscale: float | None = None,
    refine_options: _core.RefineOptions | None = None,
    reinit: ReinitConfig | None = DEFAULT_REINIT,
    query_names: Sequence[str] | None = None,
) -> RecoveryRun:
    """Refine every query (``query_names``, default the map's) from its perturbed true pose; see the module
    docstring."""
    map_ = Map.load(map_dir).require("gaussians")
    info = map_.info
    dataset = load_dataset(info.dataset_path, info.dataset_format, **info.dataset_options)
    scale = dataset.extra.get("nerf_scale")
    if scale is None:
        raise InputError(
            f"{info.dataset_path}: the {info.dataset_format} reader gives no nerf_scale for this protocol"
        )
    by_name = dataset.by_name()
    wanted = info.query_names if query_names is None else list(query_names)
    missing = [n for n in wanted if n not in by_name]
    if query_names is not None and missing:
        raise InputError(f"{missing[0]!r} (query list) is not an image of {info.dataset_path}")
    names = [n for n in wanted if n in by_name]
    if not names:
        raise InputError(f"{map_dir}: the map has no query images to run the protocol on")
    gaussians = map_.gaussians
    options = refine_options if refine_options is not None else _core.RefineOptions(optimizer=refiner)
    if options.optimizer.value != refiner:
        raise InputError(f"refine_options are for {options.optimizer.value!r} but the refiner is {refiner!r}")
    downscale = float(info.downscale if downscale is None else downscale)
    deltas = sample_preset(preset, len(names), seed, translation_scale=1.0 / scale)
    truth, starts, estimates, records, seconds = {}, {}, {}, [], []
    for name, delta in zip(names, deltas, strict=True):
        frame = by_name[name]
        color, i = load_color(frame, downscale)
        start = apply_perturbation(frame.cam_from_world, delta)
        t0 = time.perf_counter()
        initial, reinit_record = start, None
        if reinit is not None:
            initial, reinit_record = reinitialize(gaussians, i, color, start, reinit)
        out = _core.refine_pose(gaussians, camera_of(i), color, initial, options=options)
        seconds.append(time.perf_counter() - t0)
        truth[name], starts[name] = frame.cam_from_world, start
        estimates[name] = np.asarray(out.cam_from_world, dtype=np.float64)
        records.append(
            {"name": name, "status": out.status, "iterations": out.iterations, "reinit": reinit_record}
        )
    result = evaluate(estimates, truth, scale=scale)
    start_result = evaluate(starts, truth, scale=scale)
    t, r = LLFF_SUCCESS_THRESHOLDS
    return RecoveryRun(
        preset,
        refiner,
        result,
        start_result,
        success_rate(result.records, t, r),
        success_rate(start_result.records, t, r),
        float(np.median(seconds)),
        records,
    )


RECOVERY_HEADER = ["preset", "refiner", "re-init", "queries", "success start", "success refined", "t < 0.05"]
RECOVERY_HEADER += ["r < 5°", "median t (units)", "median r (°)", "median s/query"]


def recovery_table(
    map_dir: Path,
    *,
    presets: Sequence[str] = ("small", "medium"),
    refiners: Sequence[str] = ("gauss-newton", "adam"),
    seed: int = 0,
    reinit: ReinitConfig | None = DEFAULT_REINIT,
    query_names: Sequence[str] | None = None,
) -> tuple[Table, dict[str, dict]]:
    """`pose_recovery` for every (preset, refiner) (`logs eval --protocol perturb`): one table row each
    (success rates, of the start and refined, and the paper's translation and rotation success rates each on
    its own, median errors and seconds), and the same as ``{"preset/refiner": {...}}`` for JSON."""
    rows = []
    summary = {}
    t_ok, r_ok = LLFF_SUCCESS_THRESHOLDS
    for preset in presets:
        for refiner in refiners:
            run = pose_recovery(
                map_dir, preset=preset, refiner=refiner, seed=seed, reinit=reinit, query_names=query_names
            )
            r = run.result
            t_rate = float(np.mean([q.t_err < t_ok for q in r.records])) if r.records else 0.0
            r_rate = float(np.mean([q.r_err < r_ok for q in r.records])) if r.records else 0.0
            accepted = sum(bool((q.get("reinit") or {}).get("accepted")) for q in run.records)
            rows.append(
                [
                    preset,
                    refiner,
                    "off" if reinit is None else f"{accepted}/{len(run.records)}",
                    str(r.num_queries),
                    f"{100 * run.success_start:.1f} %",
                    f"{100 * run.success:.1f} %",
                    f"{100 * t_rate:.1f} %",
                    f"{100 * r_rate:.1f} %",
                    f"{r.median_translation_m:.4f}",
                    f"{r.median_rotation_deg:.3f}",
                    f"{run.median_seconds:.2f}",
                ]
            )
            summary[f"{preset}/{refiner}"] = {
                "success": run.success,
                "success_translation": t_rate,
                "success_rotation": r_rate,
                "success_start": run.success_start,
                "reinit_accepted": None if reinit is None else accepted,
                "median_seconds": run.median_seconds,
                **r.to_dict(),
            }
    return Table(RECOVERY_HEADER, rows, align=["left"] * 3 + ["right"] * 8), summary
