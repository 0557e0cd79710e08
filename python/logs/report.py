"""A static evaluation report: error CDFs, a per-query scatter, render overlays and an ``index.html``.

Contract of `write_report(out_dir, results, ...)` (``out_dir`` is created if needed):
- ``cdf.png`` (`CDF_SIZE` pixels): left the translation, right the rotation error CDF, one step curve per
  method; the y axis is the fraction of ALL queries (failures never arrive, so a curve ends below 1); log x.
- ``scatter.png`` (`SCATTER_SIZE`): rotation vs translation error per query (log-log), one colour per method;
  with two methods a grey segment joins each query's two points (e.g. PnP → refined); dashed lines at the
  success thresholds. Failed queries are not drawable and are counted in the legend.
- ``overlays/NN_<name>.png`` for up to ``num_overlays`` queries of ``overlay_method`` (default: the last
  method) that succeeded and have an `OverlaySource`: the worst ``num_overlays // 2`` and the best
  ``num_overlays - num_overlays // 2``, ranked by ``t_err / median(t_err) + r_err / median(r_err)`` over the
  successful queries. Each image (`compose_overlay`) has a `OVERLAY_HEADER`-pixel title band (name, errors)
  above panels separated by `OVERLAY_GAP` pixels: [query upper-left / map rendered at the estimated pose
  lower-right, split on the image diagonal] [mean absolute RGB difference, colour-mapped 0..`DIFF_VMAX`]
  [mask over the query, only when the source has a ``mask_path``]. Panels are the query's intrinsics scaled
  down to at most `OVERLAY_MAX_WIDTH` pixels wide (rendering needs ``gaussians``).
- ``index.html``: one self-contained static page with relative links only: the summary (the tables and lines
  passed as ``summary``, `logs.tables` blocks, else `evaluate.metrics_table`), the plots, the overlays, the
  per-query errors (collapsed) and links to the ``attachments`` (file name → text, written beside it).
- The report is built in ``out_dir.partial`` and moved into place when complete (`report_output`): an existing
  ``out_dir`` is only replaced when it is a report logs wrote (or an empty folder). Every file is written
  atomically (temp file + rename). Problems that only cost an overlay or a mask (an
  unreadable image, a missing mask file) do not stop the report: they are listed in ``ReportFiles.notes``
  and on the page.
"""

from __future__ import annotations

import html
import io
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from logs import _core, tables
from logs.datasets import Intrinsics, load_rgb
from logs.datasets.images import decode_image
from logs.errors import InputError, LogsError
from logs.evaluate import STATUS_OK, EvalResult, metrics_table
from logs.fileio import OutputDir, write_bytes, write_png, write_text
from logs.status import STATUS_UNCERTAIN
from logs.tables import Block, Table

if TYPE_CHECKING:
    from matplotlib.axis import Axis
    from matplotlib.figure import Figure

CDF_SIZE = (1000, 400)  # width, height in pixels
SCATTER_SIZE = (640, 520)
OVERLAY_MAX_WIDTH = 480
OVERLAY_HEADER = 24
OVERLAY_GAP = 4
DIFF_VMAX = 0.3  # mean absolute RGB difference shown at the top of the colour map
_DPI = 100

# translation_unit -> (factor from the records' unit, axis label)
_UNITS = {"cm": (100.0, "cm"), "m": (1.0, "m"), "units": (1.0, "units")}


@dataclass(frozen=True)
class OverlaySource:
    """What an overlay of one query needs: its image, intrinsics and the estimated pose to render at."""

    image_path: Path
    intrinsics: Intrinsics
    cam_from_world: np.ndarray  # [4, 4] estimated pose
    mask_path: Path | None = None  # PNG, non-zero = inside the mask


@dataclass
class ReportFiles:
    """Paths `write_report` wrote (all inside ``out_dir``) and the notes shown on the page."""

    index: Path
    cdf: Path
    scatter: Path
    overlays: dict[str, Path] = field(default_factory=dict)  # query name -> PNG, worst first then best
    attachments: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    confidence: Path | None = None  # confidence.png, when the diagnostics gave confidences

    def moved(self, old: Path, new: Path) -> ReportFiles:
        """The same files after their folder moved from ``old`` to ``new``."""

        def move(path: Path) -> Path:
            return new / path.relative_to(old)

        return ReportFiles(
            move(self.index),
            move(self.cdf),
            move(self.scatter),
            {name: move(p) for name, p in self.overlays.items()},
            [move(p) for p in self.attachments],
            list(self.notes),
            None if self.confidence is None else move(self.confidence),
        )


def report_output(path: str | os.PathLike[str], flag: str = "--report") -> OutputDir:
    """The report folder as a directory output: an existing one is only replaced when logs wrote it."""
    return OutputDir(path, "report", flag)


def _save_figure(figure: Figure, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure)  # Agg canvas: no pyplot, no global backend state
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=_DPI)
    write_bytes(path, buffer.getvalue())


# ----------------------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------------------


def _plain_log_labels(axis: Axis) -> None:
    """Log-axis tick labels as plain numbers (0.2, 5, 10 rather than 2×10⁻¹); minor ticks 2 and 5 labelled
    when the axis spans at most three decades."""
    from matplotlib.ticker import Formatter

    class Plain(Formatter):
        def __init__(self, minor: bool) -> None:
            self.minor = minor

        def __call__(self, x: float, pos: int | None = None) -> str:
            if not (x > 0 and math.isfinite(x)):
                return ""
            if self.minor:
                lo, hi = sorted(self.axis.get_view_interval()) if self.axis is not None else (1.0, 10.0)
                mantissa = round(x / 10 ** math.floor(math.log10(x) + 1e-9), 6)
                if lo <= 0 or math.log10(hi / lo) > 3.0 or mantissa not in (2.0, 5.0):
                    return ""
            return f"{x:g}"

    axis.set_major_formatter(Plain(minor=False))
    axis.set_minor_formatter(Plain(minor=True))


def _errors(result: EvalResult, factor: float) -> tuple[np.ndarray, np.ndarray]:
    ok = [r for r in result.records if r.status == STATUS_OK and math.isfinite(r.t_err)]
    return (
        np.array([r.t_err * factor for r in ok], dtype=np.float64),
        np.array([r.r_err for r in ok], dtype=np.float64),
    )


def _floor(values: Sequence[np.ndarray], default: float, decades: float = 5.0) -> float:
    """The left end of a log axis: half the smallest positive value, but at most ``decades`` below the
    largest (smaller errors, e.g. exact zeros, are drawn at this floor)."""
    positive = np.concatenate([v[v > 0] for v in values]) if values else np.zeros(0)
    if not positive.size:
        return default
    return max(float(positive.min()) / 2.0, float(positive.max()) * 10.0**-decades)


def plot_cdf(
    path: str | os.PathLike[str], results: Mapping[str, EvalResult], *, translation_unit: str = "cm"
) -> None:
    """Write the translation / rotation error CDFs (one curve per method) as a `CDF_SIZE` PNG."""
    from matplotlib.figure import Figure

    factor, unit = _UNITS[translation_unit]
    figure = Figure(figsize=(CDF_SIZE[0] / _DPI, CDF_SIZE[1] / _DPI), dpi=_DPI, layout="constrained")
    axes = figure.subplots(1, 2)
    per_method = {m: _errors(r, factor) for m, r in results.items()}
    for k, (ax, label) in enumerate(
        zip(axes, (f"translation error ({unit})", "rotation error (°)"), strict=True)
    ):
        floor = _floor([e[k] for e in per_method.values()], 1e-3)
        top = floor * 10.0
        for method, errors in per_method.items():
            result = results[method]
            values = np.sort(np.maximum(errors[k], floor))
            fraction = np.arange(1, values.size + 1) / result.num_queries
            x = np.concatenate([[floor], values])
            y = np.concatenate([[0.0], fraction])
            if values.size:
                top = max(top, float(values[-1]) * 1.5)
            failed = f", {result.num_failed} failed" if result.num_failed else ""
            ax.step(x, y, where="post", label=f"{method} (n={result.num_queries}{failed})")
        ax.set_xscale("log")
        _plain_log_labels(ax.xaxis)
        ax.set_xlim(floor / 1.5, top)  # curves clipped at the floor stay visible
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of queries")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="lower right", fontsize="small")
    _save_figure(figure, Path(path))


def plot_scatter(
    path: str | os.PathLike[str],
    results: Mapping[str, EvalResult],
    *,
    translation_unit: str = "cm",
    success: tuple[float, float] | None = None,
) -> None:
    """Write the per-query rotation-vs-translation error scatter (log-log) as a `SCATTER_SIZE` PNG."""
    from matplotlib.figure import Figure

    factor, unit = _UNITS[translation_unit]
    figure = Figure(figsize=(SCATTER_SIZE[0] / _DPI, SCATTER_SIZE[1] / _DPI), dpi=_DPI, layout="constrained")
    ax = figure.subplots()
    per_method = {m: _errors(r, factor) for m, r in results.items()}
    t_floor = _floor([e[0] for e in per_method.values()], 1e-3)
    r_floor = _floor([e[1] for e in per_method.values()], 1e-3)
    methods = list(results)
    if len(methods) == 2:
        first = {r.name: r for r in results[methods[0]].records if r.status == STATUS_OK}
        for r in results[methods[1]].records:
            a = first.get(r.name)
            if a is not None and r.status == STATUS_OK:
                ax.plot(
                    [max(a.t_err * factor, t_floor), max(r.t_err * factor, t_floor)],
                    [max(a.r_err, r_floor), max(r.r_err, r_floor)],
                    color="0.75",
                    linewidth=0.6,
                    zorder=1,
                )
    for method, (t, r) in per_method.items():
        failed = results[method].num_failed
        note = f", {failed} failed (not shown)" if failed else ""
        ax.scatter(
            np.maximum(t, t_floor), np.maximum(r, r_floor), s=14, label=f"{method}{note}", zorder=2, alpha=0.8
        )
    t_thresh, r_thresh = success if success is not None else (0.05, 5.0)
    ax.axvline(t_thresh * factor, color="k", linestyle="--", linewidth=0.8)
    ax.axhline(r_thresh, color="k", linestyle="--", linewidth=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    _plain_log_labels(ax.xaxis)
    _plain_log_labels(ax.yaxis)
    ax.set_xlabel(f"translation error ({unit})")
    ax.set_ylabel("rotation error (°)")
    ax.set_title(f"per-query errors (dashed: {t_thresh * factor:g} {unit}, {r_thresh:g}°)", fontsize="medium")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    _save_figure(figure, Path(path))


def confidence_curve(
    confidences: Sequence[float], good: Sequence[bool]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(thresholds, precision, recall) of "confidence >= threshold" as a flag for ``good`` poses, one point per
    distinct confidence (descending): precision = good among those kept, recall = kept among the good."""
    c = np.asarray(confidences, dtype=np.float64)
    g = np.asarray(good, dtype=bool)
    thresholds = np.unique(c)[::-1]
    kept = c[None, :] >= thresholds[:, None]
    num_kept = kept.sum(axis=1)
    true_kept = (kept & g[None, :]).sum(axis=1)
    precision = true_kept / np.maximum(num_kept, 1)
    recall = true_kept / max(int(g.sum()), 1)
    return thresholds, precision, recall


def plot_confidence(
    path: str | os.PathLike[str],
    points: Sequence[Mapping[str, object]],
    *,
    threshold: float | None,
    translation_unit: str = "cm",
    success: tuple[float, float] | None = None,
) -> None:
    """Confidence against translation error (left; uncertain poses as crosses) and the precision / recall of
    "confidence >= threshold" as a flag for successful poses (right), as one PNG."""
    from matplotlib.figure import Figure

    factor, unit = _UNITS[translation_unit]
    t_ok, r_ok = success if success is not None else (0.05, 5.0)
    conf = np.array([float(p["confidence"]) for p in points])
    t_err = np.array([float(p["t_err"]) for p in points])
    r_err = np.array([float(p["r_err"]) for p in points])
    good = (t_err < t_ok) & (r_err < r_ok)
    uncertain = np.array([p.get("status") == STATUS_UNCERTAIN for p in points], dtype=bool)
    figure = Figure(
        figsize=(2 * SCATTER_SIZE[0] / _DPI, SCATTER_SIZE[1] / _DPI), dpi=_DPI, layout="constrained"
    )
    left, right = figure.subplots(1, 2)
    floor = _floor([t_err * factor], 1e-3)
    shown = np.maximum(t_err * factor, floor)
    for mask, marker, label in ((~uncertain, "o", "ok"), (uncertain, "x", "uncertain")):
        if mask.any():
            left.scatter(shown[mask], conf[mask], s=16, marker=marker, label=f"{label} ({int(mask.sum())})")
    left.axvline(t_ok * factor, color="k", linestyle="--", linewidth=0.8)
    if threshold is not None:
        left.axhline(
            threshold, color="tab:red", linestyle=":", linewidth=1.0, label=f"threshold {threshold:g}"
        )
    left.set_xscale("log")
    _plain_log_labels(left.xaxis)
    left.set_xlabel(f"translation error ({unit})")
    left.set_ylabel("confidence")
    left.set_ylim(-0.02, 1.02)
    left.set_title("confidence vs error", fontsize="medium")
    left.grid(True, which="both", alpha=0.3)
    left.legend(loc="lower left", fontsize="small")
    _, precision, recall = confidence_curve(conf, good)
    right.plot(recall, precision, marker=".", linewidth=1.0)
    if threshold is not None:
        kept = conf >= threshold
        p_at = float(good[kept].mean()) if kept.any() else float("nan")
        r_at = float(kept[good].mean()) if good.any() else float("nan")
        right.scatter(
            [r_at], [p_at], color="tab:red", zorder=3, label=f"at {threshold:g}: P {p_at:.2f}, R {r_at:.2f}"
        )
        right.legend(loc="lower left", fontsize="small")
    right.set_xlabel(f"recall (successful poses kept; success: < {t_ok * factor:g} {unit}, < {r_ok:g}°)")
    right.set_ylabel("precision (kept poses that are successful)")
    right.set_xlim(-0.02, 1.02)
    right.set_ylim(-0.02, 1.02)
    right.set_title("confidence as a flag", fontsize="medium")
    right.grid(True, alpha=0.3)
    _save_figure(figure, Path(path))


# ----------------------------------------------------------------------------------------------------------
# Overlays
# ----------------------------------------------------------------------------------------------------------


def select_overlay_queries(result: EvalResult, count: int, available: Sequence[str] | set[str]) -> list[str]:
    """Up to ``count`` successful queries in ``available``: the worst ``count // 2`` (worst first), then the
    best ``count - count // 2`` (best last); ranked by ``t / median(t) + r / median(r)``."""
    pool = [r for r in result.records if r.status == STATUS_OK and r.name in set(available)]
    if count <= 0 or not pool:
        return []
    t_med = float(np.median([r.t_err for r in pool])) or 1.0
    r_med = float(np.median([r.r_err for r in pool])) or 1.0
    ranked = sorted(pool, key=lambda r: (r.t_err / t_med + r.r_err / r_med, r.name))  # best first
    if len(ranked) <= count:
        return [r.name for r in reversed(ranked)]
    n_worst = count // 2
    n_best = count - n_worst
    worst = list(reversed(ranked[len(ranked) - n_worst :])) if n_worst else []
    best = list(reversed(ranked[:n_best]))
    return [r.name for r in worst + best]


def diagonal_split(upper_left: np.ndarray, lower_right: np.ndarray) -> np.ndarray:
    """``upper_left`` where the pixel centre satisfies ``x / W + y / H < 1``, else ``lower_right``."""
    if upper_left.shape != lower_right.shape:
        raise InputError(f"images differ in shape: {upper_left.shape} vs {lower_right.shape}")
    h, w = upper_left.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w]
    upper = (xs + 0.5) / w + (ys + 0.5) / h < 1.0
    if upper_left.ndim == 3:
        upper = upper[:, :, None]
    return np.where(upper, upper_left, lower_right)


def difference_heatmap(a: np.ndarray, b: np.ndarray, vmax: float = DIFF_VMAX) -> np.ndarray:
    """Mean absolute difference of two RGB float images, colour-mapped (inferno, 0..vmax) to float RGB."""
    from matplotlib import colormaps

    diff = np.abs(a.astype(np.float32) - b.astype(np.float32)).mean(axis=2)
    return colormaps["inferno"](np.clip(diff / vmax, 0.0, 1.0))[:, :, :3].astype(np.float32)


def _label(image: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.42) -> None:
    # A dark outline drawn at one-pixel offsets (a thicker stroke would advance the glyphs differently).
    x, y = org
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, 1), (-1, 1), (1, -1)):
        cv2.putText(image, text, (x + dx, y + dy), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def compose_overlay(
    query: np.ndarray, render: np.ndarray, mask: np.ndarray | None = None, title: str = ""
) -> np.ndarray:
    """The overlay image (uint8 RGB): title band, [diagonal split | difference heat map | mask] panels.

    ``query`` and ``render`` are float RGB [H, W, 3] in [0, 1] of the same size, ``mask`` bool [H, W].
    The result is ``OVERLAY_HEADER + H`` high and ``n * W + (n - 1) * OVERLAY_GAP`` wide (n = 2 or 3).
    """
    h, w = query.shape[:2]
    split = diagonal_split(query, render)
    panels = [split, difference_heatmap(query, render)]
    labels = ["query | render", f"|query - render|, 0..{DIFF_VMAX:g}"]
    if mask is not None:
        if mask.shape != (h, w):
            raise InputError(f"mask has shape {mask.shape}, the images are {h}x{w}")
        grey = query.mean(axis=2, keepdims=True) * 0.6
        tint = np.array([0.2, 1.0, 0.3], dtype=np.float32)
        panels.append(np.where(mask[:, :, None], 0.45 * grey + 0.55 * tint, grey).astype(np.float32))
        labels.append(f"mask ({100.0 * mask.mean():.0f}% of pixels)")
    n = len(panels)
    out = np.zeros((OVERLAY_HEADER + h, n * w + (n - 1) * OVERLAY_GAP, 3), dtype=np.uint8)
    out[:OVERLAY_HEADER] = 32
    for i, (panel, label) in enumerate(zip(panels, labels, strict=True)):
        x0 = i * (w + OVERLAY_GAP)
        tile = (np.clip(panel, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        tile = np.ascontiguousarray(tile)
        if i == 0:
            cv2.line(tile, (w - 1, 0), (0, h - 1), (255, 255, 255), 1, cv2.LINE_AA)
        _label(tile, label, (4, 14))
        out[OVERLAY_HEADER:, x0 : x0 + w] = tile
    (text_width, _), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
    _label(
        out, title, (4, OVERLAY_HEADER - 8), scale=0.45 * min(1.0, (out.shape[1] - 8) / max(text_width, 1))
    )
    return out


def render_overlay(
    gaussians: _core.Gaussians, source: OverlaySource, title: str = "", max_width: int = OVERLAY_MAX_WIDTH
) -> tuple[np.ndarray, list[str]]:
    """`compose_overlay` of one query rendered with ``gaussians`` at its estimated pose; (image, notes)."""
    notes: list[str] = []
    intr = source.intrinsics
    image = load_rgb(source.image_path)
    if image.shape[:2] != (intr.height, intr.width):
        raise InputError(
            f"{source.image_path}: image is {image.shape[1]}x{image.shape[0]} but its intrinsics say "
            f"{intr.width}x{intr.height}"
        )
    small = intr.scaled(min(1.0, max_width / intr.width))
    size = (small.width, small.height)
    if size != (intr.width, intr.height):
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    camera = _core.Camera(small.fx, small.fy, small.cx, small.cy, small.width, small.height)
    rendered = _core.render(gaussians, camera, np.asarray(source.cam_from_world, dtype=np.float64))
    color = np.clip(rendered.color, 0.0, 1.0)
    mask = None
    if source.mask_path is not None:
        try:
            raw = decode_image(source.mask_path, "grey")
            mask = cv2.resize(raw, size, interpolation=cv2.INTER_NEAREST) > 0
        except (OSError, LogsError) as err:
            notes.append(f"mask {source.mask_path} missing or unreadable ({err}); overlay drawn without it")
    return compose_overlay(image, color, mask, title), notes


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "query"


# ----------------------------------------------------------------------------------------------------------
# The page
# ----------------------------------------------------------------------------------------------------------


_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 2px 8px; text-align: right; }
th:first-child, td:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #ddd; }
figure { margin: 0.5em 0 1.2em 0; }
figcaption { font-size: 0.85em; color: #555; }
.fail { color: #b00; }
"""


def _fmt(value: float, factor: float = 1.0, digits: int = 3) -> str:
    return "inf" if not math.isfinite(value) else f"{value * factor:.{digits}f}"


def _query_table(results: Mapping[str, EvalResult], factor: float, unit: str) -> Table:
    methods = list(results)
    by_method = {m: {r.name: r for r in results[m].records} for m in methods}
    names = sorted({r.name for m in methods for r in results[m].records})
    header = ["query"]
    for m in methods:
        header += [f"{m} status", f"{m} t ({unit})", f"{m} r (°)"]
    rows, classes = [], {}
    for i, name in enumerate(names):
        row = [name]
        for m in methods:
            r = by_method[m].get(name)
            if r is None:
                row += ["", "", ""]
                continue
            if r.status != STATUS_OK:
                classes[(i, len(row))] = "fail"
            row += [r.status, _fmt(r.t_err, factor), _fmt(r.r_err)]
        rows.append(row)
    return Table(header, rows, classes=classes)


def write_report(
    out_dir: str | os.PathLike[str],
    results: EvalResult | Mapping[str, EvalResult],
    *,
    summary: Sequence[Block] | None = None,
    gaussians: _core.Gaussians | None = None,
    overlay_sources: Mapping[str, OverlaySource] | None = None,
    num_overlays: int = 6,
    overlay_method: str | None = None,
    translation_unit: str = "cm",
    success: tuple[float, float] | None = None,
    attachments: Mapping[str, str] | None = None,
    notes: Sequence[str] = (),
    title: str = "logs evaluation report",
    confidence_points: Sequence[Mapping[str, object]] = (),
    confidence_threshold: float | None = None,
) -> ReportFiles:
    """Write the report into ``out_dir`` (see the module docstring); returns the paths written.

    ``results`` is one `EvalResult` (shown as "estimate") or ``{method: EvalResult}`` in column order.
    ``gaussians`` is a ``logs._core.Gaussians``; overlays need it and ``overlay_sources``.
    ``confidence_points`` (``{name, status, confidence, t_err, r_err}``, e.g.
    `logs.eval_inputs.Diagnostics.confidence_points`) add confidence.png and the list of uncertain queries.
    """
    if isinstance(results, EvalResult):
        results = {"estimate": results}
    results = dict(results)
    if not results:
        raise InputError("write_report: no results")
    if translation_unit not in _UNITS:
        raise InputError(f"translation_unit must be one of {sorted(_UNITS)}, got {translation_unit!r}")
    if overlay_method is None:
        overlay_method = list(results)[-1]
    if overlay_method not in results:
        raise InputError(f"overlay_method {overlay_method!r} is not one of {list(results)}")
    for name in attachments or {}:
        if Path(name).name != name or name in ("index.html", "cdf.png", "scatter.png", "confidence.png"):
            raise InputError(f"attachment name {name!r} must be a plain file name not used by the report")
    output = report_output(out_dir)
    out = output.open()
    try:
        factor, unit = _UNITS[translation_unit]
        files = ReportFiles(index=out / "index.html", cdf=out / "cdf.png", scatter=out / "scatter.png")
        files.notes.extend(notes)

        plot_cdf(files.cdf, results, translation_unit=translation_unit)
        plot_scatter(files.scatter, results, translation_unit=translation_unit, success=success)
        if confidence_points:
            files.confidence = out / "confidence.png"
            plot_confidence(
                files.confidence,
                confidence_points,
                threshold=confidence_threshold,
                translation_unit=translation_unit,
                success=success,
            )

        sources = dict(overlay_sources or {})
        chosen: list[str] = []
        if num_overlays > 0 and sources:
            if gaussians is None:
                files.notes.append("no overlays: no map (Gaussians) given to render with")
            else:
                chosen = select_overlay_queries(results[overlay_method], num_overlays, set(sources))
                if not chosen:
                    files.notes.append(f"no overlays: no successful {overlay_method} query has an image")
        records = {r.name: r for r in results[overlay_method].records}
        n_worst = num_overlays // 2 if len(chosen) == num_overlays else 0
        captions: dict[str, str] = {}
        if chosen:
            (out / "overlays").mkdir(exist_ok=True)
        for i, name in enumerate(chosen):
            r = records[name]
            text = (
                f"{name}: {_fmt(r.t_err, factor, 2)} {unit}, {_fmt(r.r_err, 1.0, 2)} deg ({overlay_method})"
            )
            try:
                image, overlay_notes = render_overlay(gaussians, sources[name], text)
            except (OSError, LogsError) as err:
                files.notes.append(f"overlay of {name!r} skipped: {err}")
                continue
            files.notes.extend(overlay_notes)
            path = out / "overlays" / f"{i:02d}_{_safe_name(name)}.png"
            write_png(path, image)
            files.overlays[name] = path
            group = "worst" if i < n_worst else ("best" if n_worst else "")
            captions[name] = (f"{group}: " if group else "") + text

        for name, text in (attachments or {}).items():
            path = out / name
            write_text(path, text)
            files.attachments.append(path)

        if summary is None:
            summary = [metrics_table(results, translation_unit=translation_unit, success=success)]
        parts = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
            f"<h1>{html.escape(title)}</h1>",
            "<h2>Summary</h2>",
            tables.html(summary),
        ]
        if files.attachments:
            links = " · ".join(
                f'<a href="{html.escape(p.name)}">{html.escape(p.name)}</a>' for p in files.attachments
            )
            parts.append(f"<p>Files: {links}</p>")
        parts += [
            "<h2>Error distributions</h2>",
            '<figure><img src="cdf.png" alt="error CDFs"><figcaption>Cumulative fraction of all queries below '
            "each error (failures never arrive).</figcaption></figure>",
            '<figure><img src="scatter.png" alt="per-query error scatter"><figcaption>Per-query rotation vs '
            "translation error.</figcaption></figure>",
        ]
        if files.confidence is not None:
            parts += [
                "<h2>Confidence</h2>",
                '<figure><img src="confidence.png" alt="confidence vs error"><figcaption>Each pose\'s '
                "confidence against its error (uncertain poses included), and the precision / recall of the "
                "confidence as a flag for successful poses.</figcaption></figure>",
            ]
            uncertain = [p for p in confidence_points if p.get("status") == STATUS_UNCERTAIN]
            if uncertain:
                rows = [
                    [
                        str(p["name"]),
                        f"{float(p['confidence']):.3f}",
                        _fmt(float(p["t_err"]), factor, 2),
                        _fmt(float(p["r_err"]), 1.0, 2),
                    ]
                    for p in sorted(uncertain, key=lambda p: float(p["confidence"]))
                ]
                caption = f"{len(uncertain)} uncertain queries (not counted as localized)"
                parts.append(
                    Table(["query", "confidence", f"t ({unit})", "r (°)"], rows, caption=caption).html()
                )
        if files.overlays:
            parts.append("<h2>Overlays</h2>")
            parts.append(
                "<p>Left: the query (upper left) and the map rendered at the estimated pose (lower right), split "
                f"on the diagonal. Middle: mean absolute RGB difference (0 to {DIFF_VMAX:g}, inferno). Right, "
                "when present: the refinement mask.</p>"
            )
            for name, path in files.overlays.items():
                rel = path.relative_to(out).as_posix()
                parts.append(
                    f'<figure><a href="{html.escape(rel)}"><img src="{html.escape(rel)}" alt="{html.escape(name)}">'
                    f"</a><figcaption>{html.escape(captions[name])}</figcaption></figure>"
                )
        if files.notes:
            parts.append(
                "<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in files.notes) + "</ul>"
            )
        parts += [
            "<h2>Per-query errors</h2>",
            "<details><summary>show all queries</summary>",
            _query_table(results, factor, unit).html(),
            "</details>",
            "</body></html>",
        ]
        write_text(files.index, "\n".join(parts) + "\n")
    except BaseException:
        output.discard()
        raise
    return files.moved(out, output.commit())


__all__ = [
    "CDF_SIZE",
    "DIFF_VMAX",
    "OVERLAY_GAP",
    "OVERLAY_HEADER",
    "OVERLAY_MAX_WIDTH",
    "SCATTER_SIZE",
    "OverlaySource",
    "ReportFiles",
    "compose_overlay",
    "confidence_curve",
    "diagonal_split",
    "difference_heatmap",
    "plot_cdf",
    "plot_confidence",
    "plot_scatter",
    "render_overlay",
    "select_overlay_queries",
    "write_report",
]
