"""logs.diagnostics: the per-query record of `logs localize` and the file of them (written by localize, read by
eval, view and localize --resume)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from logs.diagnostics import (
    FORMAT,
    VERSION,
    CoarseRecord,
    DiagnosticsRecord,
    document,
    read_diagnostics,
    write_diagnostics,
)
from logs.errors import InputError


def pose(x: float) -> list[list[float]]:
    m = np.eye(4)
    m[:3, 3] = [x, 0.25, -1.5]
    return m.tolist()


def full_record() -> dict:
    """A record with every key, as `logs localize` writes it."""
    return {
        "name": "seq-01/frame-000010",
        "status": "ok",
        "reason": None,
        "confidence": 0.8125,
        "cam_from_world": pose(0.1),
        "timings": {"coarse_features": 0.25, "refine": 1.5, "total": 2.0},
        "coarse_status": "ok",
        "coarse_detail": "41 inliers of 60",
        "coarse_cam_from_world": pose(0.2),
        "num_inliers": 41,
        "num_correspondences": 60,
        "retrieved": ["a", "b"],
        "place": ["a"],
        "coarse_mode": "exhaustive",
        "coarse_path": "place 1",
        "coarse_attempts": [{"images": ["a"], "reason": None, "inliers": 41}],
        "evidence": {"inliers": 41, "inlier_ratio": 0.68, "second_shift_m": None},
        "refinement": {"accepted": True, "iterations": 12, "alignment": {"applied": False, "reason": "off"}},
    }


def test_a_record_round_trips_to_the_same_json():
    data = full_record()
    record = DiagnosticsRecord.from_dict(data, "d.json")
    assert record.name == data["name"] and record.status == "ok" and record.confidence == 0.8125
    assert record.cam_from_world.shape == (4, 4) and record.cam_from_world[0, 3] == 0.1
    assert record.coarse is not None and record.coarse.num_inliers == 41 and record.coarse.path == "place 1"
    assert record.to_dict() == data
    assert json.dumps(record.to_dict()) == json.dumps(data)  # same keys in the same order
    # It reads as its JSON object too.
    assert record["status"] == "ok" and "refinement" in record and dict(record) == data


def test_a_failed_query_without_coarse_stage_or_refinement():
    record = DiagnosticsRecord("q", "failed", "no_matches", 0.0, None, {"total": 0.1})
    assert record.to_dict() == {
        "name": "q",
        "status": "failed",
        "reason": "no_matches",
        "confidence": 0.0,
        "cam_from_world": None,
        "timings": {"total": 0.1},
    }
    again = DiagnosticsRecord.from_dict(record.to_dict())
    assert again.coarse is None and again.refinement is None and again.to_dict() == record.to_dict()
    # A PnP failure: a coarse block whose pose is null.
    failed = DiagnosticsRecord("q", "failed", "pnp_failed", coarse=CoarseRecord("failed"))
    assert failed.to_dict()["coarse_cam_from_world"] is None and "coarse_cam_from_world" in failed


def test_partial_records_unknown_keys_and_3x4_poses():
    record = DiagnosticsRecord.from_dict(
        {"coarse_cam_from_world": pose(0.0)[:3], "mine": [1, 2]}, "d.json", name="q0"
    )
    assert record.name == "q0" and record.status is None and record.timings == {}
    assert record.coarse is not None and record.coarse.cam_from_world.shape == (4, 4)
    assert record.extra == {"mine": [1, 2]} and record.to_dict()["mine"] == [1, 2]


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("status", 3, "'status' must be a string or null, got 3"),
        ("confidence", "high", "'confidence' must be a number or null"),
        ("confidence", True, "'confidence' must be a number or null"),
        ("cam_from_world", [[1, 0], [0, 1]], "'cam_from_world' must be 4x4 (or 3x4), got shape (2, 2)"),
        ("coarse_cam_from_world", [["a"]], "'coarse_cam_from_world' is not a numeric matrix"),
        ("num_inliers", 4.5, "'num_inliers' must be an integer or null"),
        ("retrieved", ["a", 1], "'retrieved' must be a list of strings"),
        ("coarse_attempts", [1], "'coarse_attempts' must be a list of objects"),
        ("refinement", [], "'refinement' must be an object or null"),
        ("timings", [1], "'timings' must be an object"),
        ("timings", {"pnp": -1}, "timing 'pnp' must be a non-negative number, got -1"),
    ],
)
def test_a_damaged_field_names_the_file_the_query_and_the_field(tmp_path, field, value, message):
    path = tmp_path / "diag.json"
    path.write_text(json.dumps({"format": FORMAT, "queries": [full_record() | {field: value}]}))
    with pytest.raises(InputError) as err:
        read_diagnostics(path)
    where = f"{path}: query 'seq-01/frame-000010': "
    assert str(err.value).startswith(where) and message in str(err.value), str(err.value)


def test_the_file_written_is_read_back(tmp_path):
    path = tmp_path / "diag.json"
    records = [DiagnosticsRecord.from_dict(full_record()), DiagnosticsRecord("b", "failed", "no_matches")]
    write_diagnostics(path, {"config": {"refiner": "adam"}}, records)
    data = json.loads(path.read_text())
    assert list(data) == ["format", "version", "settings", "queries"]
    assert data["format"] == FORMAT and data["version"] == VERSION
    assert data == document({"config": {"refiner": "adam"}}, records)
    read = read_diagnostics(path)
    assert read.format == FORMAT and read.settings == {"config": {"refiner": "adam"}}
    assert [r.to_dict() for r in read.records] == [r.to_dict() for r in records]


def test_the_layouts_eval_accepts_and_what_is_refused(tmp_path):
    (tmp_path / "list.json").write_text(json.dumps([full_record()]))
    read = read_diagnostics(tmp_path / "list.json")
    assert read.format is None and read.settings is None and read.records[0].name == "seq-01/frame-000010"
    (tmp_path / "named.json").write_text(json.dumps({"q0": {"status": "ok"}}))
    assert read_diagnostics(tmp_path / "named.json").records[0].name == "q0"
    cases = {
        "other.json": ({"format": "logs-benchmark", "queries": []}, "format is 'logs-benchmark'"),
        "newer.json": ({"format": FORMAT, "version": VERSION + 1, "queries": []}, "is newer than"),
        "noqueries.json": ({"format": FORMAT, "version": VERSION}, "no list of query records"),
        "twice.json": ([{"name": "a"}, {"name": "a"}], "duplicate record for 'a'"),
        "noname.json": ([{"status": "ok"}], "record 0 must be an object with a string 'name'"),
        "scalar.json": (3, "expected a list of per-query records"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_text(json.dumps(data))
        with pytest.raises(InputError, match=message) as err:
            read_diagnostics(tmp_path / name)
        assert str(err.value).startswith(str(tmp_path / name)), name
