"""The diagnostics of `logs localize`: one record per query, and the file that holds them.

This module is the one place that knows the schema: `logs localize` writes the file through it
(`write_diagnostics`), `logs localize --resume` reads it back (`read_diagnostics`), and `logs eval` and
`logs view` read it through `logs.eval_inputs.load_diagnostics`, which reads with `read_diagnostics` too.

The file (`FORMAT`, `VERSION`) is one JSON object::

    {"format": "logs-localize-diagnostics", "version": 1, "settings": {...}, "queries": [record, ...]}

``settings`` is what the results depend on besides the queries (`logs.localize.Localizer.settings`: the map,
the digest of its map.json, the configuration); ``queries`` holds one record per query (`DiagnosticsRecord`),
in the batch's order. A record's keys, in the order they are written:

- ``name``; ``status`` (`logs.status`: ok, uncertain, failed) and ``reason`` (why not ok, else null);
  ``confidence`` (`logs.confidence`); ``cam_from_world`` (4x4 nested list; null without a pose);
  ``timings`` ``{stage: seconds}``;
- when the coarse stage ran (`CoarseRecord`): ``coarse_status``, ``coarse_detail``, ``coarse_cam_from_world``
  (null: PnP found no pose), ``num_inliers``, ``num_correspondences``, ``retrieved``, ``place``,
  ``coarse_mode``, ``coarse_path``, ``coarse_attempts``;
- ``evidence`` (`logs.confidence.Evidence.to_dict`) and ``refinement`` (the core's refinement result and the
  alignment), each only when there is one.

Reading checks every field it knows and names the file, the query and the field in its error (`InputError`);
keys it does not know are kept as they are (`DiagnosticsRecord.extra`) and written back after the others. It
also takes what `logs eval` has always accepted besides the file above: a bare list of records or an object
``{name: record}`` (neither has settings), records holding only some of the keys (a missing one reads as
null, missing ``timings`` as ``{}``) and 3x4 matrices (completed to 4x4). A file without a ``version`` is
version 1; a newer version than `VERSION` is refused.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from logs.errors import InputError
from logs.fileio import read_json, write_json

FORMAT = "logs-localize-diagnostics"
VERSION = 1

# The JSON keys of a record's coarse block (`CoarseRecord`), in the order they are written.
COARSE_KEYS = (
    "coarse_status",
    "coarse_detail",
    "coarse_cam_from_world",
    "num_inliers",
    "num_correspondences",
    "retrieved",
    "place",
    "coarse_mode",
    "coarse_path",
    "coarse_attempts",
)
# Every key of a record, in the order they are written.
KEYS = (
    "name",
    "status",
    "reason",
    "confidence",
    "cam_from_world",
    "timings",
    *COARSE_KEYS,
    "evidence",
    "refinement",
)


class _Fields:
    """Typed reads of one record's JSON object; every error begins with ``where`` (file and query)."""

    def __init__(self, data: Mapping[str, object], where: str) -> None:
        self.data, self.where = data, where

    def _fail(self, key: str, expected: str) -> InputError:
        shown = repr(self.data[key])
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        return InputError(f"{self.where}: {key!r} must be {expected}, got {shown}")

    def text(self, key: str) -> str | None:
        value = self.data.get(key)
        if value is None or isinstance(value, str):
            return value
        raise self._fail(key, "a string or null")

    def number(self, key: str) -> float | None:
        value = self.data.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._fail(key, "a number or null")
        return float(value)

    def integer(self, key: str) -> int | None:
        value = self.data.get(key)
        if value is None or (isinstance(value, int) and not isinstance(value, bool)):
            return value
        raise self._fail(key, "an integer or null")

    def object(self, key: str) -> dict | None:
        value = self.data.get(key)
        if value is None or isinstance(value, dict):
            return value
        raise self._fail(key, "an object or null")

    def _list_of(self, key: str, kind: type, expected: str) -> list:
        value = self.data.get(key)
        if value is None:
            return []
        if isinstance(value, list) and all(isinstance(v, kind) for v in value):
            return list(value)
        raise self._fail(key, expected)

    def strings(self, key: str) -> list[str]:
        return self._list_of(key, str, "a list of strings")

    def objects(self, key: str) -> list[dict]:
        return self._list_of(key, dict, "a list of objects")

    def matrix(self, key: str) -> np.ndarray | None:
        """A 4x4 float64 pose (a 3x4 one gets the row [0, 0, 0, 1]), or None."""
        value = self.data.get(key)
        if value is None:
            return None
        try:
            m = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{self.where}: {key!r} is not a numeric matrix") from None
        if m.shape == (3, 4):
            m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
        if m.shape != (4, 4):
            raise InputError(f"{self.where}: {key!r} must be 4x4 (or 3x4), got shape {m.shape}")
        return m

    def timings(self, key: str = "timings") -> dict[str, float]:
        value = self.data.get(key)
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            raise InputError(f"{self.where}: {key!r} must be an object {{stage: seconds}}")
        out: dict[str, float] = {}
        for stage, seconds in value.items():
            if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not seconds >= 0:
                raise InputError(
                    f"{self.where}: timing {stage!r} must be a non-negative number, got {seconds!r}"
                )
            out[str(stage)] = float(seconds)
        return out


def _list(matrix: np.ndarray | None) -> list | None:
    return None if matrix is None else np.asarray(matrix, dtype=np.float64).tolist()


@dataclass(frozen=True, eq=False)
class CoarseRecord:
    """What the coarse stage (`logs.coarse.CoarseResult`) found for a query, as its record holds it."""

    status: str | None  # "ok" or "failed"
    detail: str | None = None
    cam_from_world: np.ndarray | None = None  # [4, 4] PnP pose; None when PnP found none
    num_inliers: int | None = None
    num_correspondences: int | None = None
    retrieved: list[str] = field(default_factory=list)  # the ranked mapping images, best first
    place: list[str] = field(default_factory=list)  # the mapping images of the place that gave the pose
    mode: str | None = None  # "exhaustive" or "retrieval"
    path: str | None = None  # the attempt that gave the pose ("place K", "image K")
    attempts: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "coarse_status": self.status,
            "coarse_detail": self.detail,
            "coarse_cam_from_world": _list(self.cam_from_world),
            "num_inliers": self.num_inliers,
            "num_correspondences": self.num_correspondences,
            "retrieved": list(self.retrieved),
            "place": list(self.place),
            "coarse_mode": self.mode,
            "coarse_path": self.path,
            "coarse_attempts": list(self.attempts),
        }

    @classmethod
    def _read(cls, fields: _Fields) -> CoarseRecord:
        return cls(
            status=fields.text("coarse_status"),
            detail=fields.text("coarse_detail"),
            cam_from_world=fields.matrix("coarse_cam_from_world"),
            num_inliers=fields.integer("num_inliers"),
            num_correspondences=fields.integer("num_correspondences"),
            retrieved=fields.strings("retrieved"),
            place=fields.strings("place"),
            mode=fields.text("coarse_mode"),
            path=fields.text("coarse_path"),
            attempts=fields.objects("coarse_attempts"),
        )


@dataclass(frozen=True, eq=False)
class DiagnosticsRecord(Mapping[str, object]):
    """One query's record (see the module docstring for its keys).

    It also reads as the JSON object it is written as (a read-only mapping of `to_dict`): ``record["status"]``,
    ``"refinement" in record``, ``dict(record)``.
    """

    name: str
    status: str | None = None
    reason: str | None = None
    confidence: float | None = None
    cam_from_world: np.ndarray | None = None  # [4, 4] final pose; None without one
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage
    coarse: CoarseRecord | None = None  # None: the record says nothing of the coarse stage
    evidence: dict | None = None
    refinement: dict | None = None
    extra: dict = field(default_factory=dict)  # keys this schema does not know, kept as they were read

    def to_dict(self) -> dict:
        """The JSON object of the record (the same keys and values `logs localize` has always written)."""
        out: dict = {
            "name": self.name,
            "status": self.status,
            "reason": self.reason,
            "confidence": self.confidence,
            "cam_from_world": _list(self.cam_from_world),
            "timings": dict(self.timings),
        }
        if self.coarse is not None:
            out |= self.coarse.to_dict()
        if self.evidence is not None:
            out["evidence"] = self.evidence
        if self.refinement is not None:
            out["refinement"] = self.refinement
        return out | self.extra

    @classmethod
    def from_dict(
        cls, data: object, where: str | os.PathLike[str] = "diagnostics", name: str | None = None
    ) -> DiagnosticsRecord:
        """A record from its JSON object, every known field checked. ``where`` (the file) begins every error;
        ``name`` is the query's name when the object holds none (a file keyed by name)."""
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: record {name!r} must be an object")
        query = data.get("name", name)
        if not isinstance(query, str):
            raise InputError(f"{where}: 'name' must be a string, got {query!r}")
        fields = _Fields(data, f"{where}: query {query!r}")
        return cls(
            name=query,
            status=fields.text("status"),
            reason=fields.text("reason"),
            confidence=fields.number("confidence"),
            cam_from_world=fields.matrix("cam_from_world"),
            timings=fields.timings(),
            coarse=CoarseRecord._read(fields) if any(k in data for k in COARSE_KEYS) else None,
            evidence=fields.object("evidence"),
            refinement=fields.object("refinement"),
            extra={k: v for k, v in data.items() if k not in KEYS},
        )

    def __getitem__(self, key: str) -> object:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())


def document(settings: Mapping[str, object] | None, records: Iterable[DiagnosticsRecord]) -> dict:
    """The diagnostics file's content: format, version, the run's settings and the per-query records."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "settings": settings,
        "queries": [r.to_dict() for r in records],
    }


def write_diagnostics(
    path: str | os.PathLike[str],
    settings: Mapping[str, object] | None,
    records: Iterable[DiagnosticsRecord],
) -> None:
    """Write the diagnostics file (`document`) atomically."""
    write_json(path, document(settings, records))


@dataclass
class DiagnosticsFile:
    """What `read_diagnostics` read: the records in file order, and the settings of a localize file."""

    path: Path
    records: list[DiagnosticsRecord]
    settings: dict | None = None  # None: not given (a bare list or an object keyed by name)
    format: str | None = None  # `FORMAT` when the file says it is the diagnostics of logs localize


def read_diagnostics(path: str | os.PathLike[str]) -> DiagnosticsFile:
    """Read a diagnostics file (see the module docstring for what it may hold); a malformed one, a foreign
    ``format``, a newer ``version`` or a damaged record raise `InputError` naming the file and the field."""
    path = Path(path)
    data = read_json(path, "diagnostics file")
    if isinstance(data, dict) and ("format" in data or isinstance(data.get("queries"), list)):
        fmt = data.get("format")
        if fmt is not None and fmt != FORMAT:
            raise InputError(f"{path}: the file's format is {fmt!r}, not the diagnostics of logs localize")
        version = data.get("version", 1)
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise InputError(f"{path}: 'version' must be a positive integer, got {version!r}")
        if version > VERSION:
            raise InputError(
                f"{path}: diagnostics version {version} is newer than this logs reads ({VERSION}); update logs"
            )
        settings = data.get("settings")
        if settings is not None and not isinstance(settings, dict):
            raise InputError(f"{path}: 'settings' must be an object")
        queries = data.get("queries")
        if not isinstance(queries, list):
            raise InputError(f"{path}: damaged diagnostics (no list of query records)")
        return DiagnosticsFile(path, _listed(queries, path), settings, fmt)
    if isinstance(data, list):
        return DiagnosticsFile(path, _listed(data, path))
    if isinstance(data, dict):
        return DiagnosticsFile(path, [DiagnosticsRecord.from_dict(r, path, str(k)) for k, r in data.items()])
    raise InputError(f"{path}: expected a list of per-query records or an object keyed by query name")


def _listed(items: list, path: Path) -> list[DiagnosticsRecord]:
    records: dict[str, DiagnosticsRecord] = {}
    for i, item in enumerate(items):
        if not isinstance(item, dict) or not isinstance(item.get("name"), str):
            raise InputError(f"{path}: record {i} must be an object with a string 'name'")
        if item["name"] in records:
            raise InputError(f"{path}: duplicate record for {item['name']!r}")
        records[item["name"]] = DiagnosticsRecord.from_dict(item, path)
    return list(records.values())


__all__ = [
    "COARSE_KEYS",
    "FORMAT",
    "KEYS",
    "VERSION",
    "CoarseRecord",
    "DiagnosticsFile",
    "DiagnosticsRecord",
    "document",
    "read_diagnostics",
    "write_diagnostics",
]
