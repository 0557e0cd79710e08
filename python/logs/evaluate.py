"""Pose-accuracy metrics: per-query errors, medians, recalls, CSV and the metric table (`logs.tables`).

Contract:
- Translation error = distance between the camera centres of the estimated and the ground-truth
  ``cam_from_world`` poses, multiplied by ``scale`` (1 for metric datasets; the NeRF scale for LLFF /
  Mip-NeRF 360, so that errors are in NeRF units). Rotation error = angle of ``R_est R_gt^T`` in degrees,
  in ``[0, 180]``, computed as ``2 atan2(|q_xyz|, |q_w|)`` of its quaternion, accurate near 0 and near 180.
- Queries are matched by name, never by order. A ground-truth query that is absent from the estimates
  (status ``"missing"``) or whose estimate is ``None`` (status ``"failed"``) is a failure: its errors are
  ``inf``, it counts in ``num_failed``, in the medians and in the denominators of the recalls; it is never
  dropped. An estimate whose name is not in the ground truth raises `InputError` (it almost always means the
  names are spelled differently, e.g. with and without a ``seq-01/`` prefix), unless ``allow_extra=True``,
  in which case such names are ignored and listed in ``EvalResult.ignored_names``.
- Medians are over all queries (failures as ``inf``, so the median is ``inf`` once half of them fail).
  Recall at (t, r) = fraction of ALL ground-truth queries with ``t_err < t`` and ``r_err < r`` (strict, as in
  hloc). Thresholds are in metres (in NeRF units when ``scale`` converts to NeRF units; the key names keep
  saying "cm" / "m").
- ``EvalResult.to_dict()`` is JSON-able with ``json.dumps(..., allow_nan=False)``: an infinite median is
  written as ``null``. The per-query CSV writes infinite errors as ``inf`` (``float("inf")`` reads it back).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .fileio import write_text
from .geometry import camera_center, check_pose, rotation_angle
from .tables import Table

# (key, translation threshold in metres, rotation threshold in degrees), the paper's recall thresholds.
RECALL_THRESHOLDS: tuple[tuple[str, float, float], ...] = (
    ("1cm_1deg", 0.01, 1.0),
    ("2cm_2deg", 0.02, 2.0),
    ("3cm_3deg", 0.03, 3.0),
    ("5cm_5deg", 0.05, 5.0),
    ("25cm_2deg", 0.25, 2.0),
    ("50cm_5deg", 0.50, 5.0),
    ("5m_10deg", 5.0, 10.0),
)

# The LLFF / Mip-NeRF 360 pose-recovery success criterion: error < 0.05 NeRF units and < 5 degrees.
LLFF_SUCCESS_THRESHOLDS: tuple[float, float] = (0.05, 5.0)

STATUS_OK = "ok"
STATUS_FAILED = "failed"  # the method returned None for this query
STATUS_MISSING = "missing"  # the query is not in the estimates at all


@dataclass(frozen=True)
class QueryRecord:
    """Errors of one query: ``t_err`` in metres (times ``scale``), ``r_err`` in degrees; ``inf`` on failure."""

    name: str
    t_err: float
    r_err: float
    status: str  # "ok", "failed" or "missing"


@dataclass(frozen=True)
class EvalResult:
    """Summary of one method on one query set; build it with `evaluate` or `EvalResult.from_records`."""

    records: list[QueryRecord]  # sorted by name
    num_queries: int
    num_failed: int
    median_translation_m: float  # inf when at least half of the queries failed
    median_rotation_deg: float
    recall: dict[str, float]  # RECALL_THRESHOLDS key -> fraction of all queries
    scale: float = 1.0
    ignored_names: list[str] = field(default_factory=list)  # estimates not in the ground truth (allow_extra)

    @classmethod
    def from_records(
        cls, records: Sequence[QueryRecord], *, scale: float = 1.0, ignored_names: Sequence[str] = ()
    ) -> EvalResult:
        """Medians and recalls of already computed per-query records (at least one)."""
        if not records:
            raise InputError("no queries to evaluate")
        ordered = sorted(records, key=lambda r: r.name)
        t_errs = np.array([r.t_err for r in ordered], dtype=np.float64)
        r_errs = np.array([r.r_err for r in ordered], dtype=np.float64)
        if np.any(np.isnan(t_errs)) or np.any(np.isnan(r_errs)):
            raise InputError("errors must not be NaN (use inf for failures)")
        recall = {key: success_rate(ordered, t, r) for key, t, r in RECALL_THRESHOLDS}
        return cls(
            records=ordered,
            num_queries=len(ordered),
            num_failed=sum(r.status != STATUS_OK for r in ordered),
            median_translation_m=float(np.median(t_errs)),
            median_rotation_deg=float(np.median(r_errs)),
            recall=recall,
            scale=float(scale),
            ignored_names=sorted(ignored_names),
        )

    def to_dict(self) -> dict:
        """The summary as a JSON-able dict; infinite medians become ``None`` (JSON ``null``)."""
        return {
            "num_queries": self.num_queries,
            "num_failed": self.num_failed,
            "median_translation_m": _finite_or_none(self.median_translation_m),
            "median_rotation_deg": _finite_or_none(self.median_rotation_deg),
            "recall": dict(self.recall),
            "scale": self.scale,
            "num_ignored": len(self.ignored_names),
        }


def pose_errors(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """``(translation error, rotation error in degrees)`` of an estimated vs a ground-truth cam_from_world.

    Both poses must be rigid 4x4 matrices (`InputError` otherwise). The translation error is not scaled.
    """
    est = check_pose(est, "estimated pose")
    gt = check_pose(gt, "ground-truth pose")
    t_err = float(np.linalg.norm(camera_center(est) - camera_center(gt)))
    r_err = math.degrees(rotation_angle(est[:3, :3] @ gt[:3, :3].T))
    return t_err, r_err


def evaluate(
    estimates: Mapping[str, np.ndarray | None],
    ground_truth: Mapping[str, np.ndarray],
    *,
    scale: float = 1.0,
    allow_extra: bool = False,
) -> EvalResult:
    """Evaluate estimated poses against the ground truth, matched by name (see the module docstring)."""
    if not math.isfinite(scale) or scale <= 0.0:
        raise InputError(f"scale must be a positive finite number, got {scale}")
    if not ground_truth:
        raise InputError("the ground truth has no queries")
    extra = sorted(set(estimates) - set(ground_truth))
    if extra and not allow_extra:
        shown = ", ".join(repr(n) for n in extra[:5]) + (", ..." if len(extra) > 5 else "")
        raise InputError(
            f"{len(extra)} estimated queries are not in the ground truth ({shown}); "
            "check the name spelling, or pass allow_extra=True to ignore them"
        )
    records = []
    for name in sorted(ground_truth):
        gt = ground_truth[name]
        if name not in estimates:
            check_pose(gt, f"ground truth of {name!r}")
            records.append(QueryRecord(name, math.inf, math.inf, STATUS_MISSING))
        elif estimates[name] is None:
            check_pose(gt, f"ground truth of {name!r}")
            records.append(QueryRecord(name, math.inf, math.inf, STATUS_FAILED))
        else:
            try:
                t_err, r_err = pose_errors(estimates[name], gt)
            except InputError as exc:
                raise InputError(f"query {name!r}: {exc}") from None
            records.append(QueryRecord(name, t_err * scale, r_err, STATUS_OK))
    return EvalResult.from_records(records, scale=scale, ignored_names=extra)


def success_rate(records: Sequence[QueryRecord], t_thresh: float, r_thresh_deg: float) -> float:
    """Fraction of ``records`` with ``t_err < t_thresh`` and ``r_err < r_thresh_deg`` (failures never succeed).

    For the LLFF protocol use ``LLFF_SUCCESS_THRESHOLDS`` (0.05 NeRF units, 5 degrees) on records evaluated
    with ``scale`` = the NeRF scale.
    """
    if not records:
        raise InputError("no records")
    if math.isnan(t_thresh) or math.isnan(r_thresh_deg):
        raise InputError("thresholds must not be NaN")
    hits = sum(1 for r in records if r.t_err < t_thresh and r.r_err < r_thresh_deg)
    return hits / len(records)


def write_query_csv(path: str | os.PathLike[str], records: Sequence[QueryRecord] | EvalResult) -> None:
    """Write per-query records (columns ``name,status,t_err,r_err_deg``, sorted by name) atomically."""
    if isinstance(records, EvalResult):
        records = records.records
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["name", "status", "t_err", "r_err_deg"])
    for r in sorted(records, key=lambda r: r.name):
        writer.writerow([r.name, r.status, repr(float(r.t_err)), repr(float(r.r_err))])
    write_text(path, buffer.getvalue())


# translation_unit -> (factor from metres / NeRF units, label)
_TRANSLATION_UNITS = {"cm": (100.0, "cm"), "m": (1.0, "m"), "units": (1.0, "units")}


def markdown_table(
    results: Mapping[str, EvalResult],
    *,
    translation_unit: str = "cm",
    success: tuple[float, float] | None = None,
) -> str:
    """`metrics_table` as Markdown."""
    return metrics_table(results, translation_unit=translation_unit, success=success).markdown()


def metrics_table(
    results: Mapping[str, EvalResult],
    *,
    translation_unit: str = "cm",
    success: tuple[float, float] | None = None,
) -> Table:
    """A table with one column per named method (in the mapping's order) and one row per metric.

    ``translation_unit`` is "cm" or "m" for metric datasets, "units" for NeRF units (no conversion). With
    ``success = (t, r)`` a row "success rate" (see `success_rate`) is added, e.g. ``LLFF_SUCCESS_THRESHOLDS``.
    Infinite medians are shown as ``inf``.
    """
    if not results:
        raise InputError("no results to tabulate")
    if translation_unit not in _TRANSLATION_UNITS:
        raise InputError(
            f"translation_unit must be one of {sorted(_TRANSLATION_UNITS)}, got {translation_unit!r}"
        )
    factor, unit = _TRANSLATION_UNITS[translation_unit]
    t_digits = 2 if translation_unit == "cm" else 4
    methods = list(results)
    rows: list[tuple[str, list[str]]] = [
        ("queries", [str(results[m].num_queries) for m in methods]),
        ("failed", [str(results[m].num_failed) for m in methods]),
        (
            f"median translation ({unit})",
            [_fmt(results[m].median_translation_m * factor, t_digits) for m in methods],
        ),
        ("median rotation (°)", [_fmt(results[m].median_rotation_deg, 2) for m in methods]),
    ]
    for key, t, r in RECALL_THRESHOLDS:
        label = f"recall {_fmt_threshold(t)}, {r:g}° (%)"
        rows.append((label, [_fmt(100.0 * results[m].recall[key], 1) for m in methods]))
    if success is not None:
        t, r = success
        label = f"success (t < {t:g}, r < {r:g}°) (%)"  # t in the records' unit (metres or NeRF units)
        rows.append((label, [_fmt(100.0 * success_rate(results[m].records, t, r), 1) for m in methods]))
    return Table(["metric", *methods], [[label, *cells] for label, cells in rows])


def _fmt(value: float, digits: int) -> str:
    return "inf" if math.isinf(value) else f"{value:.{digits}f}"


def _fmt_threshold(t_metres: float) -> str:
    return f"{t_metres:g} m" if t_metres >= 1.0 else f"{100.0 * t_metres:g} cm"


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
