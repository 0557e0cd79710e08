"""Evaluate a pose file against ground truth: Markdown table on stdout, optional CSV, JSON, Markdown, report.

Usage: ``python -m logs eval POSES.txt --gt (DATASET --format F [--query-list FILE] | GT_POSES.txt)
[--diagnostics DIAG.json] [--csv FILE] [--json FILE] [--markdown FILE] [--report DIR [--map MAP_DIR]
[--overlays N]] [--scale S | --nerf-units] [--success T R] [--allow-extra]``

Contract:
- Ground truth: ``--gt`` naming a FILE is a pose file (``name qw qx qy qz tx ty tz``); naming a DIRECTORY is a
  dataset read with ``--format`` (its query split: `select_split` with no option), whose frames also give the
  query images and intrinsics for the report's overlays. ``--query-list FILE`` (one name per line, ``#``
  comments) restricts the ground truth to the listed queries (any frame of the dataset, or any name of the
  ground-truth pose file); an unknown name is an error.
- Names are matched after `strip_image_suffix` on every side (pose file, ground truth, diagnostics), so
  ``frame-000010.color.png`` matches ``frame-000010``; two names that strip to the same one are an error. A
  ground-truth query missing from the pose file is a failure (never dropped); an estimate that is not a
  ground-truth query is an error unless ``--allow-extra`` (then it is ignored and reported).
- Units: translation errors are in metres times ``--scale`` (default 1). ``--nerf-units`` takes the scale
  from an LLFF dataset's ``extra["nerf_scale"]`` (the ``--gt`` dataset, else the ``--map``'s dataset) and
  adds the LLFF success row (< 0.05 units and < 5 degrees) to the table. With a scale other than 1 the table
  shows translations without unit conversion ("units"), else in centimetres.
- Diagnostics (``--diagnostics DIAG.json``, what `logs localize` writes; the schema and what else is read:
  `logs.diagnostics`): records holding ``name``, ``status``, ``coarse_cam_from_world`` (null = PnP failed),
  ``cam_from_world``, ``timings`` ``{stage: seconds}``, ``confidence`` (`logs.confidence`; the report plots
  it against the error); a damaged field is an error naming the file, the query and the field. A query
  whose record says ``uncertain`` counts as a failure even when the pose file holds its pose (written with
  ``localize --keep-uncertain``), unless ``--accept-uncertain``. When any record holds a coarse pose, the
  table shows a "PnP" column (from those poses; a query with no record or a null coarse pose is a PnP
  failure) beside the "refined" column (the pose file). Timings add a second table: median seconds per stage
  and of the per-query total, over the records that have the stage.
- Outputs: the Markdown (metric table, then the timing table and status counts when there are diagnostics)
  goes to stdout; ``--markdown`` writes the same text; ``--json`` writes `EvalResult.to_dict()` of the main
  (refined) result plus ``"coarse"`` (the PnP result's dict), ``"timings"``, ``"status_counts"``,
  ``"ignored_names"``, ``"translation_unit"``; ``--csv`` writes one row per query: ``name,status,t_err,
  r_err_deg`` (as `evaluate.write_query_csv`), then ``pnp_status,pnp_t_err,pnp_r_err_deg`` with PnP poses,
  ``diag_status`` and ``time_<stage>`` columns with diagnostics. All files are written atomically, and only
  after everything was read and evaluated, so an error leaves no output file. ``--report DIR`` writes
  `logs.report.write_report` (plots, overlays when ``--map`` is given, ``index.html``) plus ``metrics.json``
  and ``queries.csv`` in DIR, and with ``--map`` a ``view.json`` naming the inputs (`logs.view.view_spec`)
  that ``logs view DIR`` reopens the 3D view from.
- ``--protocol perturb`` runs the LLFF / Mip-NeRF 360 pose-recovery protocol on ``--map`` instead
  (`logs.protocol.recovery_table`): one row per ``--preset`` and ``--refiner``, to stdout, ``--markdown`` and
  ``--json``.

This module is the command (`logs.cli`); it reads its inputs with `logs.eval_inputs` and computes the
evaluation and its outputs with `logs.eval_results` (the tables: `logs.tables`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from logs import tables
from logs.datasets.split import read_name_list
from logs.errors import InputError
from logs.eval_inputs import (
    GroundTruth,
    ground_truth_options,
    load_diagnostics,
    load_ground_truth,
    map_dataset,
    nerf_scale,
    normalize_names,
)
from logs.eval_results import (
    REFINED_LABEL,
    Evaluation,
    evaluate_poses,
    query_csv,
    summary_blocks,
    summary_dict,
)
from logs.evaluate import LLFF_SUCCESS_THRESHOLDS
from logs.fileio import check_distinct, check_output_file, is_inside, write_json, write_text
from logs.mapdir import Map
from logs.options import non_negative_int, positive_float
from logs.poses import read_poses
from logs.report import report_output
from logs.tables import Block


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter  # keep the module docstring's layout
    parser.add_argument(
        "poses",
        type=Path,
        nargs="?",
        metavar="POSES.txt",
        help="estimated poses (name qw qx qy qz tx ty tz); not used by --protocol perturb",
    )
    parser.add_argument(
        "--gt",
        type=Path,
        metavar="PATH",
        help="ground truth: a pose file, or a dataset directory (then --format is required)",
    )
    parser.add_argument(
        "--protocol",
        choices=("poses", "perturb"),
        default="poses",
        help="poses: evaluate POSES.txt (default); perturb: the LLFF/Mip-NeRF 360 pose-recovery protocol on "
        "--map (refine from the true poses perturbed by --preset, success at < 0.05 units and < 5 deg)",
    )
    parser.add_argument(
        "--preset",
        choices=("small", "medium"),
        action="append",
        help="perturbation level(s) (both by default)",
    )
    parser.add_argument(
        "--refiner", choices=("gauss-newton", "adam"), action="append", help="refiner(s) (both by default)"
    )
    parser.add_argument("--seed", type=int, default=0, help="perturbation seed (perturb protocol)")
    parser.add_argument(
        "--no-reinit",
        action="store_true",
        help="perturb protocol: refine from the perturbed pose directly, without first re-initialising from "
        "features matched against renders of the map (logs.reinit)",
    )
    parser.add_argument(
        "--format", dest="dataset_format", metavar="F", help="dataset format of a --gt directory"
    )
    parser.add_argument(
        "--query-list",
        type=Path,
        metavar="FILE",
        help="evaluate only the queries listed here (the perturb protocol: refine these)",
    )
    parser.add_argument(
        "--diagnostics", type=Path, metavar="DIAG.json", help="per-query records of logs localize"
    )
    parser.add_argument("--csv", type=Path, metavar="FILE", help="write per-query errors (CSV)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the summary (JSON)")
    parser.add_argument("--markdown", type=Path, metavar="FILE", help="write the printed tables (Markdown)")
    parser.add_argument(
        "--report", type=Path, metavar="DIR", help="write plots, overlays and index.html here"
    )
    parser.add_argument("--map", type=Path, metavar="MAP_DIR", help="map to render overlays with (--report)")
    parser.add_argument(
        "--overlays",
        type=non_negative_int,
        default=6,
        metavar="N",
        help="overlay images, worst and best (6)",
    )
    units = parser.add_mutually_exclusive_group()
    units.add_argument("--scale", type=positive_float, metavar="S", help="multiply translation errors by S")
    units.add_argument(
        "--nerf-units", action="store_true", help="translation in NeRF units (LLFF dataset's nerf_scale)"
    )
    parser.add_argument(
        "--success",
        type=float,
        nargs=2,
        metavar=("T", "R"),
        help="add a success-rate row (t < T, r < R degrees); default with --nerf-units: 0.05 5",
    )
    parser.add_argument(
        "--allow-extra", action="store_true", help="ignore estimates that are not ground-truth queries"
    )
    parser.add_argument(
        "--accept-uncertain",
        action="store_true",
        help="count the poses --diagnostics marks uncertain (written with localize --keep-uncertain) as "
        "estimates; by default they are failures",
    )


def check_outputs(args: argparse.Namespace) -> None:
    """Before any work: the outputs are distinct, none is an input, each can be written (and replaced)."""
    outputs = {"--csv": args.csv, "--json": args.json, "--markdown": args.markdown}
    gt = args.gt if args.gt is not None and Path(args.gt).is_file() else None
    check_distinct(
        outputs,
        inputs={
            "pose file": args.poses,
            "--gt pose file": gt,
            "--diagnostics": args.diagnostics,
            "--query-list": args.query_list,
        },
        input_dirs={"map": args.map, "--report folder": args.report},
    )
    for flag, path in outputs.items():
        if path is not None:
            check_output_file(path, flag)
    if args.report is not None:
        report_output(args.report).check()
        inputs = [args.poses, gt, args.diagnostics, args.query_list, args.map, args.gt]
        for path in (p for p in inputs if p is not None):
            if Path(args.report).exists() and is_inside(Path(path), Path(args.report)):
                raise InputError(f"--report {args.report} would be replaced but holds the input {path}")


def run(args: argparse.Namespace) -> int:
    check_outputs(args)
    if args.protocol == "perturb":
        return _run_perturb(args)
    if args.poses is None or args.gt is None:
        raise InputError("evaluating a pose file needs POSES.txt and --gt")
    # Read and check everything first; write nothing until the evaluation succeeded.
    if args.query_list is not None and not args.query_list.is_file():
        raise FileNotFoundError(f"query list not found: {args.query_list}")
    if not args.poses.is_file():
        raise FileNotFoundError(f"pose file not found: {args.poses}")
    if args.map is not None and args.report is None:
        print("logs eval: note: --map is only used for the --report overlays", file=sys.stderr)

    loaded_map = Map.load(args.map) if args.map is not None else None  # read once: --report renders it
    map_info = loaded_map.info if loaded_map is not None else None

    gt = load_ground_truth(
        args.gt,
        args.dataset_format,
        args.query_list,
        dataset_options=ground_truth_options(map_info, args.gt, args.dataset_format),
    )
    estimates: dict[str, np.ndarray | None] = dict(read_poses(args.poses))
    diagnostics = load_diagnostics(args.diagnostics) if args.diagnostics is not None else None
    if diagnostics is not None and not args.accept_uncertain:
        estimates = normalize_names(estimates, "estimates")
        dropped = [n for n in diagnostics.uncertain_names() if estimates.get(n) is not None]
        for name in dropped:
            estimates[name] = None  # an uncertain pose is not a result (a failure), unless --accept-uncertain
        if dropped:
            print(
                f"logs eval: note: {len(dropped)} uncertain pose(s) in the pose file count as failures "
                "(--accept-uncertain counts them as estimates)",
                file=sys.stderr,
            )

    scale = 1.0
    success: tuple[float, float] | None = None
    if args.success is not None:
        success = (float(args.success[0]), float(args.success[1]))
    images_dataset = gt.dataset
    if args.nerf_units:
        if images_dataset is None and map_info is not None:
            images_dataset = map_dataset(map_info)
        scale = nerf_scale(images_dataset)
        if success is None:
            success = LLFF_SUCCESS_THRESHOLDS
    elif args.scale is not None:
        scale = args.scale

    evaluation = evaluate_poses(
        estimates,
        gt.poses,
        diagnostics=diagnostics,
        scale=scale,
        allow_extra=args.allow_extra,
        label=REFINED_LABEL if diagnostics is not None else (args.poses.stem or REFINED_LABEL),
        success=success,
    )
    if diagnostics is not None:
        mismatched = diagnostics.pose_mismatches(evaluation.estimates)
        if mismatched:
            print(
                f"logs eval: note: {len(mismatched)} diagnostics record(s) hold a cam_from_world that differs "
                f"from the pose file (e.g. {', '.join(mismatched[:3])}); the pose file is evaluated",
                file=sys.stderr,
            )
    summary = summary_blocks(evaluation)
    markdown = tables.markdown(summary)
    summary_json = json.dumps(summary_dict(evaluation), indent=2, allow_nan=False) + "\n"
    csv_text = query_csv(evaluation)

    sys.stdout.write(markdown)
    if args.markdown is not None:
        write_text(args.markdown, markdown)
    if args.json is not None:
        write_text(args.json, summary_json)
    if args.csv is not None:
        write_text(args.csv, csv_text)
    if args.report is not None:
        _write_report(args, evaluation, summary, summary_json, csv_text, gt, loaded_map)
    return 0


def _write_report(
    args: argparse.Namespace,
    evaluation: Evaluation,
    summary: list[Block],
    summary_json: str,
    csv_text: str,
    gt: GroundTruth,
    loaded_map: Map | None,
) -> None:
    from logs import report
    from logs.view import view_spec

    diag = evaluation.diagnostics
    gaussians = None
    sources: dict[str, report.OverlaySource] = {}
    notes: list[str] = []
    if args.overlays > 0:
        if loaded_map is None:
            notes.append("no overlays: pass --map MAP_DIR to render the map at the estimated poses")
        else:
            frames = gt.frames
            if not frames:
                try:
                    frames = normalize_names(map_dataset(loaded_map.info).by_name(), "map dataset")
                except (OSError, InputError) as err:
                    notes.append(f"no overlays: cannot read the map's dataset for the query images ({err})")
            estimates = evaluation.estimates
            for name, frame in frames.items():
                pose = estimates.get(name)
                if pose is not None and name in gt.poses:
                    sources[name] = report.OverlaySource(frame.image_path, frame.intrinsics, pose)
            if sources:
                gaussians = loaded_map.gaussians
    files = report.write_report(
        args.report,
        evaluation.results,
        summary=summary,
        gaussians=gaussians,
        overlay_sources=sources,
        num_overlays=args.overlays,
        overlay_method=evaluation.main,
        translation_unit=evaluation.translation_unit,
        success=evaluation.success,
        attachments={"metrics.json": summary_json, "queries.csv": csv_text, **view_spec(args)},
        notes=notes,
        title=f"logs eval: {args.poses.name} vs {gt.source}",
        confidence_points=diag.confidence_points(gt.poses, evaluation.scale) if diag is not None else (),
        confidence_threshold=diag.confidence_threshold() if diag is not None else None,
    )
    for note in files.notes:
        print(f"logs eval: note: {note}", file=sys.stderr)
    print(f"report: {files.index}", file=sys.stderr)


def _run_perturb(args: argparse.Namespace) -> int:
    """The pose-recovery protocol (`logs.protocol.recovery_table`): its table on stdout, --markdown, --json."""
    from logs.protocol import recovery_table
    from logs.reinit import ReinitConfig

    if args.map is None:
        raise InputError("--protocol perturb needs --map MAP_DIR")
    names = None
    if args.query_list is not None:
        names = [name for _, name in read_name_list(args.query_list)]
    table, summary = recovery_table(
        args.map,
        presets=args.preset or ["small", "medium"],
        refiners=args.refiner or ["gauss-newton", "adam"],
        seed=args.seed,
        reinit=None if args.no_reinit else ReinitConfig(),
        query_names=names,
    )
    markdown = table.markdown()
    sys.stdout.write(markdown)
    if args.markdown is not None:
        write_text(args.markdown, markdown)
    if args.json is not None:
        write_json(args.json, summary)
    return 0
