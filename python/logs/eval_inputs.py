"""The inputs of `logs eval`: the ground truth, the diagnostics of `logs localize`, and query names.

- Ground truth (`load_ground_truth`): a pose file (``name qw qx qy qz tx ty tz``), or a dataset directory read
  with its format (its query split: `select_split` with no option), whose frames also give the query images
  and intrinsics for the report's overlays; a query list restricts it to the listed names (an unknown name is
  an error). A dataset that a map was built from is read with the map's reader options
  (`ground_truth_options`).
- Diagnostics (`load_diagnostics`): a file `logs.diagnostics.read_diagnostics` reads, as `Diagnostics`: the
  records by name, and what `logs eval` asks of them (the PnP poses, the time per stage, the uncertain
  queries, the confidences).
- Names are matched after `strip_image_suffix` on every side (`normalize_names`): ``frame-000010.color.png``
  matches ``frame-000010``; two names that strip to the same one are an error.
"""

from __future__ import annotations

import inspect
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from logs.datasets import READERS, Dataset, Frame, load_dataset, select_split, strip_image_suffix
from logs.datasets.split import read_name_list
from logs.diagnostics import DiagnosticsRecord, read_diagnostics
from logs.errors import InputError
from logs.evaluate import pose_errors
from logs.mapdir import MapInfo
from logs.poses import read_poses
from logs.status import STATUS_UNCERTAIN

TOTAL_STAGE = "total"  # the stage of `Diagnostics.stage_times` that sums a query's stages

T = TypeVar("T")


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


def ground_truth_options(
    map_info: MapInfo | None, gt: str | Path | None, dataset_format: str | None
) -> dict[str, object]:
    """The map's dataset options when the ground truth ``gt`` is the dataset the map was built from (same
    reader setup), else none."""
    if map_info is None or gt is None or dataset_format is None or not Path(gt).is_dir():
        return {}
    same_path = Path(map_info.dataset_path).resolve() == Path(gt).resolve()
    same_format = str(map_info.dataset_format).lower() == str(dataset_format).lower()
    return reader_options(map_info) if same_path and same_format else {}


def reader_options(map_info: MapInfo) -> dict[str, object]:
    """The map's dataset options the reader accepts (map.json may also record split or other settings)."""
    reader = READERS.get(str(map_info.dataset_format).lower())
    if reader is None:
        return {}
    accepted = set(inspect.signature(reader).parameters) - {"root"}
    return {k: v for k, v in dict(map_info.dataset_options).items() if k in accepted}


def map_dataset(map_info: MapInfo) -> Dataset:
    """The dataset a map was built from, read as it was."""
    return load_dataset(map_info.dataset_path, map_info.dataset_format, **reader_options(map_info))


def nerf_scale(dataset: Dataset | None) -> float:
    """The NeRF scale of an LLFF dataset (``--nerf-units``); `InputError` for any other dataset."""
    if dataset is None:
        raise InputError("--nerf-units needs an LLFF dataset: give it as --gt DIR --format llff (or --map)")
    scale = dataset.extra.get("nerf_scale")
    if scale is None:
        raise InputError(
            f"--nerf-units: the {dataset.format} dataset at {dataset.root} has no nerf_scale "
            "(only the LLFF reader provides it); pass --scale S instead"
        )
    return float(scale)


__all__ = [
    "TOTAL_STAGE",
    "Diagnostics",
    "GroundTruth",
    "ground_truth_options",
    "load_diagnostics",
    "load_ground_truth",
    "map_dataset",
    "nerf_scale",
    "normalize_names",
    "reader_options",
]
