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
  it against the error); a damaged field is an error naming the file, the query and the field. A query whose record says ``uncertain`` counts as a failure even when the pose file holds its pose
  (written with ``localize --keep-uncertain``), unless ``--accept-uncertain``. When any
  record holds a coarse pose, the table shows a "PnP" column (from those poses; a query with no record or a
  null coarse pose is a PnP failure) beside the "refined" column (the pose file). Timings add a second table:
  median seconds per stage and of the per-query total, over the records that have the stage.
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
"""

from __future__ import annotations

import argparse
import csv
import inspect
import io
import json
import math
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from logs import tables
from logs.datasets import READERS, Dataset, Frame, load_dataset, select_split, strip_image_suffix
from logs.datasets.split import read_name_list
from logs.diagnostics import DiagnosticsRecord, read_diagnostics
from logs.errors import InputError
from logs.evaluate import (
    LLFF_SUCCESS_THRESHOLDS,
    EvalResult,
    evaluate,
    metrics_table,
    pose_errors,
    success_rate,
)
from logs.fileio import check_distinct, check_output_file, is_inside, write_json, write_text
from logs.mapdir import Map, MapInfo
from logs.poses import read_poses
from logs.report import report_output
from logs.status import STATUS_UNCERTAIN
from logs.tables import Block, Table

COARSE_LABEL = "PnP"
REFINED_LABEL = "refined"
TOTAL_STAGE = "total"

T = TypeVar("T")


# ----------------------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------------------


def normalize_names(items: Mapping[str, T], what: str) -> dict[str, T]:
    """``items`` keyed by `strip_image_suffix(name)`; two names stripping to the same one → `InputError`."""
    out: dict[str, T] = {}
    original: dict[str, str] = {}
    for name, value in items.items():
        key = strip_image_suffix(name)
        if key in out:
            raise InputError(
                f"{what}: {original[key]!r} and {name!r} are the same query once the image suffix is stripped"
            )
        out[key] = value
        original[key] = name
    return out


@dataclass
class GroundTruth:
    """Ground-truth ``cam_from_world`` poses by (suffix-stripped) name, and the dataset they came from."""

    poses: dict[str, np.ndarray]
    dataset: Dataset | None = None
    frames: dict[str, Frame] = field(default_factory=dict)  # query frames by name (dataset ground truth)
    source: str = ""


def load_ground_truth(
    path: str | Path,
    dataset_format: str | None = None,
    query_list: str | Path | None = None,
    dataset_options: Mapping[str, object] | None = None,
) -> GroundTruth:
    """Ground truth from a pose file (``path`` is a file) or a dataset's query split (a directory).

    ``dataset_format`` is required for a directory and refused for a file. ``query_list`` restricts the
    queries to the listed names (suffixes stripped); a name that is not in the source is an `InputError`.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"ground truth not found: {path}")
    entries = read_name_list(Path(query_list)) if query_list is not None else None
    if entries is not None and not entries:
        raise InputError(f"{query_list}: the query list names no query")

    if path.is_file():
        if dataset_format is not None:
            raise InputError(
                f"--format is for a dataset directory, but {path} is a file (read as a ground-truth pose file)"
            )
        poses = normalize_names(read_poses(path), str(path))
        if entries is not None:
            poses = {name: poses[name] for name in _check_listed(entries, poses, query_list, str(path))}
        if not poses:
            raise InputError(f"{path}: the ground-truth pose file holds no pose")
        return GroundTruth(poses=poses, source=str(path))

    if dataset_format is None:
        raise InputError(f"{path} is a directory: give its dataset format with --format")
    dataset = load_dataset(path, dataset_format, **dict(dataset_options or {}))
    if entries is not None:
        by_name = dataset.by_name()
        frames = [by_name[name] for name in _check_listed(entries, by_name, query_list, f"dataset {path}")]
    else:
        _, frames = select_split(dataset)
        if not frames:
            raise InputError(
                f"dataset {path} ({dataset_format}) has no query split; choose the queries with --query-list"
            )
    frames_by_name = normalize_names({f.name: f for f in frames}, f"dataset {path}")
    return GroundTruth(
        poses={name: np.asarray(f.cam_from_world, dtype=np.float64) for name, f in frames_by_name.items()},
        dataset=dataset,
        frames=frames_by_name,
        source=f"{path} ({dataset_format})",
    )


def _check_listed(
    entries: Sequence[tuple[int, str]], known: Mapping[str, object], list_path: object, what: str
) -> list[str]:
    unknown = [(lineno, name) for lineno, name in entries if name not in known]
    if unknown:
        shown = ", ".join(f"line {lineno}: {name!r}" for lineno, name in unknown[:5])
        examples = ", ".join(sorted(known)[:3])
        raise InputError(
            f"{list_path}: {len(unknown)} listed name(s) are not in {what} ({shown}); names look like: {examples}"
        )
    return sorted({name for _, name in entries})


@dataclass
class Diagnostics:
    """The diagnostics records (`logs.diagnostics.DiagnosticsRecord`) of one file by (suffix-stripped) name,
    and what `logs eval` asks of them. Records given as their JSON objects are read with
    `DiagnosticsRecord.from_dict`."""

    records: dict[str, DiagnosticsRecord]
    path: Path | None = None
    settings: dict | None = None  # the run's settings (the diagnostics object of logs localize)

    def __post_init__(self) -> None:
        where = self.path if self.path is not None else "diagnostics"
        self.records = {
            name: r if isinstance(r, DiagnosticsRecord) else DiagnosticsRecord.from_dict(r, where, name)
            for name, r in self.records.items()
        }

    @property
    def has_coarse(self) -> bool:
        return any(r.coarse is not None for r in self.records.values())

    def coarse_estimates(self) -> dict[str, np.ndarray | None]:
        """``{name: PnP pose or None}`` of the records that say something about the coarse pose."""
        return {name: r.coarse.cam_from_world for name, r in self.records.items() if r.coarse is not None}

    def stage_times(self) -> dict[str, dict[str, float]]:
        """``{stage: {name: seconds}}`` in first-seen order, then ``"total"`` (the per-query sum) if any."""
        stages: dict[str, dict[str, float]] = {}
        totals: dict[str, float] = {}
        for name, record in self.records.items():
            for stage, seconds in record.timings.items():
                stages.setdefault(stage, {})[name] = seconds
                totals[name] = totals.get(name, 0.0) + seconds
        if stages and TOTAL_STAGE not in stages:
            stages[TOTAL_STAGE] = totals
        return stages

    def median_timings(self) -> dict[str, float]:
        """Median seconds per stage (over the records with that stage), in `stage_times` order."""
        return {
            stage: float(np.median(list(values.values()))) for stage, values in self.stage_times().items()
        }

    def pose_mismatches(self, estimates: Mapping[str, np.ndarray | None], tol: float = 1e-6) -> list[str]:
        """Names whose record's ``cam_from_world`` differs from ``estimates`` (a sign of mismatched files)."""
        out = []
        for name, record in self.records.items():
            est = estimates.get(name)
            if record.cam_from_world is None or est is None:
                continue
            if not np.allclose(record.cam_from_world[:3], np.asarray(est)[:3], atol=tol, rtol=0.0):
                out.append(name)
        return sorted(out)

    def uncertain_names(self) -> list[str]:
        """Queries localize reported `uncertain` (a pose below its confidence threshold)."""
        return sorted(n for n, r in self.records.items() if r.status == STATUS_UNCERTAIN)

    def confidence_points(
        self, ground_truth: Mapping[str, np.ndarray], scale: float = 1.0
    ) -> list[dict[str, object]]:
        """``{name, status, confidence, t_err, r_err}`` of every record with a confidence and a pose that has a
        ground truth: the errors of the record's own pose (uncertain poses included), translation x ``scale``."""
        points: list[dict[str, object]] = []
        for name, record in self.records.items():
            if record.confidence is None or record.cam_from_world is None or name not in ground_truth:
                continue
            t_err, r_err = pose_errors(record.cam_from_world, ground_truth[name])
            points.append(
                {
                    "name": name,
                    "status": record.status,
                    "confidence": record.confidence,
                    "t_err": scale * t_err,
                    "r_err": r_err,
                }
            )
        return points

    def confidence_threshold(self) -> float | None:
        """The ``min_confidence`` localize ran with (diagnostics settings), if recorded."""
        value = ((self.settings or {}).get("config") or {}).get("min_confidence")
        return float(value) if isinstance(value, (int, float)) else None

    def status_counts(self) -> dict[str, int]:
        counts = Counter(r.status for r in self.records.values() if r.status is not None)
        return dict(sorted(counts.items()))


def load_diagnostics(path: str | Path) -> Diagnostics:
    """Read a diagnostics file with `logs.diagnostics.read_diagnostics` (a localize file, a list of records
    or ``{name: record}``), the records by suffix-stripped name."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"diagnostics file not found: {path}")
    read = read_diagnostics(path)
    records = normalize_names({r.name: r for r in read.records}, str(path))
    return Diagnostics(records=records, path=path, settings=read.settings)


# ----------------------------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------------------------


@dataclass
class Evaluation:
    """Everything `logs eval` reports: one `EvalResult` per method, in table order (PnP first)."""

    results: dict[str, EvalResult]
    main: str  # key of the pose file's result
    coarse: str | None = None  # key of the PnP result, if the diagnostics had coarse poses
    diagnostics: Diagnostics | None = None
    estimates: dict[str, np.ndarray | None] = field(default_factory=dict)  # the main method's, by name
    translation_unit: str = "cm"  # markdown_table unit: "cm" (metric) or "units" (scaled)
    scale: float = 1.0  # translation errors were multiplied by this
    success: tuple[float, float] | None = None

    @property
    def result(self) -> EvalResult:
        return self.results[self.main]

    def timings(self) -> dict[str, float]:
        return self.diagnostics.median_timings() if self.diagnostics is not None else {}


def evaluate_poses(
    estimates: Mapping[str, np.ndarray | None],
    ground_truth: Mapping[str, np.ndarray],
    *,
    diagnostics: Diagnostics | None = None,
    scale: float = 1.0,
    allow_extra: bool = False,
    label: str = REFINED_LABEL,
    success: tuple[float, float] | None = None,
) -> Evaluation:
    """Evaluate ``estimates`` (and the diagnostics' PnP poses, if any) against ``ground_truth`` by name.

    Names are suffix-stripped on both sides first (`normalize_names`).
    """
    estimates = normalize_names(estimates, "estimates")
    ground_truth = normalize_names(ground_truth, "ground truth")
    results: dict[str, EvalResult] = {}
    coarse = None
    if diagnostics is not None and diagnostics.has_coarse:
        coarse = COARSE_LABEL
        results[coarse] = _evaluate(
            diagnostics.coarse_estimates(), ground_truth, scale, allow_extra, "diagnostics"
        )
    results[label] = _evaluate(estimates, ground_truth, scale, allow_extra, "pose file")
    return Evaluation(
        results=results,
        main=label,
        coarse=coarse,
        diagnostics=diagnostics,
        estimates=estimates,
        translation_unit="cm" if scale == 1.0 else "units",
        success=success,
        scale=scale,
    )


def _evaluate(
    estimates: Mapping[str, np.ndarray | None],
    ground_truth: Mapping[str, np.ndarray],
    scale: float,
    allow_extra: bool,
    what: str,
) -> EvalResult:
    try:
        return evaluate(estimates, ground_truth, scale=scale, allow_extra=allow_extra)
    except InputError as err:
        hint = " (--allow-extra ignores them)" if "not in the ground truth" in str(err) else ""
        raise InputError(f"{what}: {err}{hint}") from None


def summary_dict(evaluation: Evaluation) -> dict:
    """The JSON summary: the main result's `to_dict()` plus ``coarse``, ``timings``, ``status_counts``, ..."""
    data = evaluation.result.to_dict()
    data["method"] = evaluation.main
    data["translation_unit"] = "m" if evaluation.translation_unit == "cm" else "scaled units"
    data["ignored_names"] = list(evaluation.result.ignored_names)
    if evaluation.success is not None:
        t, r = evaluation.success
        data["success"] = {"t": t, "r_deg": r, "rate": _success(evaluation.result, t, r)}
    if evaluation.coarse is not None:
        coarse = evaluation.results[evaluation.coarse]
        data["coarse"] = coarse.to_dict()
        if evaluation.success is not None:
            t, r = evaluation.success
            data["coarse"]["success"] = {"t": t, "r_deg": r, "rate": _success(coarse, t, r)}
    if evaluation.diagnostics is not None:
        times = evaluation.diagnostics.stage_times()
        data["timings"] = {
            "median_s": evaluation.timings(),
            "count": {stage: len(v) for stage, v in times.items()},
        }
        data["status_counts"] = evaluation.diagnostics.status_counts()
    return data


def _success(result: EvalResult, t: float, r: float) -> float:
    return success_rate(result.records, t, r)


def summary_blocks(evaluation: Evaluation) -> list[Block]:
    """The metric table (methods side by side), then the timing table and status counts when available, and
    a line naming the ignored estimates (`logs.tables` blocks: stdout and --markdown, and the report)."""
    blocks: list[Block] = [
        metrics_table(
            evaluation.results, translation_unit=evaluation.translation_unit, success=evaluation.success
        )
    ]
    diag = evaluation.diagnostics
    if diag is not None:
        timings = diag.median_timings()
        if timings:
            counts = {stage: len(v) for stage, v in diag.stage_times().items()}
            rows = [[stage, f"{seconds:.3f}", str(counts[stage])] for stage, seconds in timings.items()]
            blocks.append(Table(["stage", "median time (s)", "queries"], rows))
        statuses = diag.status_counts()
        if statuses:
            blocks.append("status: " + ", ".join(f"{status} {n}" for status, n in statuses.items()))
    ignored = evaluation.result.ignored_names
    if ignored:
        shown = ", ".join(ignored[:5]) + (", ..." if len(ignored) > 5 else "")
        blocks.append(f"ignored {len(ignored)} estimate(s) not in the ground truth: {shown}")
    return blocks


def summary_markdown(evaluation: Evaluation) -> str:
    """`summary_blocks` as Markdown (what `logs eval` prints)."""
    return tables.markdown(summary_blocks(evaluation))


def query_csv(evaluation: Evaluation) -> str:
    """The per-query CSV text (see the module docstring for the columns)."""
    main = {r.name: r for r in evaluation.result.records}
    coarse = (
        {r.name: r for r in evaluation.results[evaluation.coarse].records}
        if evaluation.coarse is not None
        else None
    )
    diag = evaluation.diagnostics
    times = diag.stage_times() if diag is not None else {}
    header = ["name", "status", "t_err", "r_err_deg"]
    if coarse is not None:
        header += ["pnp_status", "pnp_t_err", "pnp_r_err_deg"]
    if diag is not None:
        header.append("diag_status")
    stages = list(evaluation.timings())
    header += [f"time_{stage}" for stage in stages]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for name in sorted(main):
        r = main[name]
        row = [name, r.status, repr(float(r.t_err)), repr(float(r.r_err))]
        if coarse is not None:
            c = coarse[name]
            row += [c.status, repr(float(c.t_err)), repr(float(c.r_err))]
        if diag is not None:
            record = diag.records.get(name)
            row.append("" if record is None or record.status is None else record.status)
        row += [repr(times[stage][name]) if name in times[stage] else "" for stage in stages]
        writer.writerow(row)
    return buffer.getvalue()


# ----------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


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
        type=_non_negative_int,
        default=6,
        metavar="N",
        help="overlay images, worst and best (6)",
    )
    units = parser.add_mutually_exclusive_group()
    units.add_argument("--scale", type=_positive_float, metavar="S", help="multiply translation errors by S")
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

    map_info = Map.load(args.map).info if args.map is not None else None

    gt = load_ground_truth(
        args.gt, args.dataset_format, args.query_list, dataset_options=_map_options(map_info, args)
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
            images_dataset = _map_dataset(map_info)
        scale = _nerf_scale(images_dataset)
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
        _write_report(args, evaluation, summary, summary_json, csv_text, gt, map_info)
    return 0


def _map_options(map_info: MapInfo | None, args: argparse.Namespace) -> dict:
    """The map's dataset options when ``--gt`` is the dataset the map was built from (same reader setup)."""
    if map_info is None or args.dataset_format is None or not Path(args.gt).is_dir():
        return {}
    same_path = Path(map_info.dataset_path).resolve() == Path(args.gt).resolve()
    same_format = str(map_info.dataset_format).lower() == str(args.dataset_format).lower()
    return _reader_options(map_info) if same_path and same_format else {}


def _reader_options(map_info: MapInfo) -> dict:
    """The map's dataset options the reader accepts (map.json may also record split or other settings)."""
    reader = READERS.get(str(map_info.dataset_format).lower())
    if reader is None:
        return {}
    accepted = set(inspect.signature(reader).parameters) - {"root"}
    return {k: v for k, v in dict(map_info.dataset_options).items() if k in accepted}


def _map_dataset(map_info: MapInfo) -> Dataset:
    return load_dataset(map_info.dataset_path, map_info.dataset_format, **_reader_options(map_info))


def _nerf_scale(dataset: Dataset | None) -> float:
    if dataset is None:
        raise InputError("--nerf-units needs an LLFF dataset: give it as --gt DIR --format llff (or --map)")
    scale = dataset.extra.get("nerf_scale")
    if scale is None:
        raise InputError(
            f"--nerf-units: the {dataset.format} dataset at {dataset.root} has no nerf_scale "
            "(only the LLFF reader provides it); pass --scale S instead"
        )
    return float(scale)


def _write_report(
    args: argparse.Namespace,
    evaluation: Evaluation,
    summary: list[Block],
    summary_json: str,
    csv_text: str,
    gt: GroundTruth,
    map_info: MapInfo | None,
) -> None:
    from logs import report
    from logs.view import view_spec

    diag = evaluation.diagnostics
    gaussians = None
    sources: dict[str, report.OverlaySource] = {}
    notes: list[str] = []
    if args.overlays > 0:
        if args.map is None:
            notes.append("no overlays: pass --map MAP_DIR to render the map at the estimated poses")
        else:
            frames = gt.frames
            if not frames and map_info is not None:
                try:
                    frames = normalize_names(_map_dataset(map_info).by_name(), "map dataset")
                except (OSError, InputError) as err:
                    notes.append(f"no overlays: cannot read the map's dataset for the query images ({err})")
            estimates = evaluation.estimates
            for name, frame in frames.items():
                if estimates.get(name) is not None and name in gt.poses:
                    sources[name] = report.OverlaySource(frame.image_path, frame.intrinsics, estimates[name])
            if sources:
                gaussians = Map.load(args.map).gaussians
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


__all__ = [
    "Diagnostics",
    "Evaluation",
    "GroundTruth",
    "evaluate_poses",
    "load_diagnostics",
    "load_ground_truth",
    "normalize_names",
    "query_csv",
    "summary_blocks",
    "summary_dict",
    "summary_markdown",
]


def _run_perturb(args: argparse.Namespace) -> int:
    """The pose-recovery protocol: one table row per (preset, refiner), success rates and median errors."""
    from logs.protocol import pose_recovery
    from logs.reinit import ReinitConfig

    if args.map is None:
        raise InputError("--protocol perturb needs --map MAP_DIR")
    rows = []
    summary = {}
    t_ok, r_ok = LLFF_SUCCESS_THRESHOLDS
    reinit = None if args.no_reinit else ReinitConfig()
    names = None
    if args.query_list is not None:
        names = [name for _, name in read_name_list(args.query_list)]
    for preset in args.preset or ["small", "medium"]:
        for refiner in args.refiner or ["gauss-newton", "adam"]:
            run = pose_recovery(
                args.map, preset=preset, refiner=refiner, seed=args.seed, reinit=reinit, query_names=names
            )
            r = run.result
            # The paper's table: translation and rotation success rates, each on its own.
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
    header = ["preset", "refiner", "re-init", "queries", "success start", "success refined", "t < 0.05"]
    header += ["r < 5°", "median t (units)", "median r (°)", "median s/query"]
    markdown = Table(header, rows, align=["left"] * 3 + ["right"] * 8).markdown()
    sys.stdout.write(markdown)
    if args.markdown is not None:
        write_text(args.markdown, markdown)
    if args.json is not None:
        write_json(args.json, summary)
    return 0
