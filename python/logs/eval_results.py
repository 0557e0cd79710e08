"""What `logs eval` computes and writes: the evaluation of a pose file (and of the diagnostics' PnP poses)
against the ground truth, the summary as JSON (`summary_dict`), as tables (`summary_blocks`, `logs.tables`:
Markdown on stdout and ``--markdown``, HTML in the report) and the per-query CSV (`query_csv`).

- `evaluate_poses`: one `EvalResult` per method, PnP first (from the diagnostics' ``coarse_cam_from_world``,
  when any record has one: a query with no record or a null coarse pose is a PnP failure), then the pose
  file's ("refined" with diagnostics). Names are suffix-stripped on every side (`normalize_names`).
- `summary_dict`: `EvalResult.to_dict()` of the main result plus ``"method"``, ``"translation_unit"``,
  ``"ignored_names"``, ``"success"`` (with a success threshold), ``"coarse"`` (the PnP result's dict),
  ``"timings"`` (median seconds and record count per stage) and ``"status_counts"``.
- `summary_blocks`: the metric table (methods side by side), then, with diagnostics, the timing table
  (median seconds per stage and of the per-query total, over the records that have the stage) and the status
  counts, and a line naming the ignored estimates.
- `query_csv`: one row per query: ``name,status,t_err,r_err_deg`` (as `evaluate.write_query_csv`), then
  ``pnp_status,pnp_t_err,pnp_r_err_deg`` with PnP poses, ``diag_status`` and ``time_<stage>`` columns with
  diagnostics.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from logs import tables
from logs.errors import InputError
from logs.eval_inputs import Diagnostics, normalize_names
from logs.evaluate import EvalResult, evaluate, metrics_table, success_rate
from logs.tables import Block, Table

COARSE_LABEL = "PnP"
REFINED_LABEL = "refined"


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


__all__ = [
    "COARSE_LABEL",
    "REFINED_LABEL",
    "Evaluation",
    "evaluate_poses",
    "query_csv",
    "summary_blocks",
    "summary_dict",
    "summary_markdown",
]
