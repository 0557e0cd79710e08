"""Tests of logs.evaluate: pose errors, failures, name matching, recalls, JSON / CSV / Markdown output."""

from __future__ import annotations

import csv
import json
import math
import random
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from logs import evaluate as ev
from logs import geometry
from logs.errors import InputError
from logs.fileio import REGISTRY


def pose_with_center(rotmat: np.ndarray, center) -> np.ndarray:
    """cam_from_world with rotation R and camera centre c: t = -R c."""
    center = np.asarray(center, dtype=float)
    return geometry.make_pose(rotmat, -rotmat @ center)


def rot(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return geometry.exp_so3(axis / np.linalg.norm(axis) * math.radians(degrees))


GT_R = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
GT_C = np.array([1.0, 2.0, 3.0])
GT = pose_with_center(GT_R, GT_C)


# ------------------------------------------------------------------------------------------------ pose_errors


def test_pose_errors_identical_is_zero():
    assert ev.pose_errors(GT, GT) == (0.0, 0.0)


def test_pose_errors_hand_cases():
    # Same rotation, centre moved by (0, 0.03, 0.04): 5 cm.
    est = pose_with_center(GT_R, GT_C + [0.0, 0.03, 0.04])
    t, r = ev.pose_errors(est, GT)
    assert t == pytest.approx(0.05, abs=1e-15)
    assert r == pytest.approx(0.0, abs=1e-12)
    # Same centre, rotated by 30 degrees (left, in the camera frame) -> 30 degrees.
    est = pose_with_center(rot([1, 2, 3], 30.0) @ GT_R, GT_C)
    t, r = ev.pose_errors(est, GT)
    assert t == pytest.approx(0.0, abs=1e-14)
    assert r == pytest.approx(30.0, abs=1e-12)
    # A rotation in the world frame (right multiplication) has the same angle.
    est = pose_with_center(GT_R @ rot([0, 1, 0], 12.5), GT_C)
    assert ev.pose_errors(est, GT)[1] == pytest.approx(12.5, abs=1e-12)


def test_pose_errors_translation_is_camera_centre_distance_not_t_difference():
    # Rotating the camera about its own centre changes t = -R c but not the centre: zero translation error.
    est = pose_with_center(rot([0, 0, 1], 90.0) @ GT_R, GT_C)
    assert np.linalg.norm(est[:3, 3] - GT[:3, 3]) > 1.0
    assert ev.pose_errors(est, GT)[0] == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize("angle_rad", [1e-8, 1e-10, 3e-7])
def test_rotation_error_near_zero(angle_rad):
    est = pose_with_center(geometry.exp_so3(np.array([0.6, 0.0, 0.8]) * angle_rad) @ GT_R, GT_C)
    r = ev.pose_errors(est, GT)[1]
    # arccos(clip((trace - 1) / 2)) would return 0 (or ~1e-6 deg noise) here.
    assert r == pytest.approx(math.degrees(angle_rad), rel=1e-6)


@pytest.mark.parametrize("degrees", [179.999, 179.9999999, 180.0, 90.0, 1.0])
def test_rotation_error_near_180(degrees):
    for axis in ([1, 0, 0], [0, 1, 0], [0.3, -0.4, 0.5]):
        est = pose_with_center(rot(axis, degrees) @ GT_R, GT_C)
        assert ev.pose_errors(est, GT)[1] == pytest.approx(degrees, abs=1e-9)


def test_rotation_error_exactly_180_hand_matrix():
    est = geometry.make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.0])
    assert ev.pose_errors(est, np.eye(4)) == (0.0, 180.0)


def test_pose_errors_rejects_bad_poses():
    with pytest.raises(InputError):
        ev.pose_errors(np.eye(3), GT)
    with pytest.raises(InputError):
        ev.pose_errors(np.diag([1.0, 1.0, 2.0, 1.0]), GT)
    with pytest.raises(InputError):
        ev.pose_errors(GT, np.full((4, 4), np.nan))


# ------------------------------------------------------------------------------------------------ evaluate


def hand_case():
    """Five queries with hand-known errors: (t in m, r in deg)."""
    gt = {f"q{i}": pose_with_center(rot([i, 1, 0], 10.0 * i), [i, 0.0, 1.0]) for i in range(5)}
    est = {
        "q0": gt["q0"],  # (0, 0)
        "q1": pose_with_center(rot([1, 0, 0], 1.5) @ gt["q1"][:3, :3], [1.015, 0.0, 1.0]),  # (1.5 cm, 1.5)
        "q2": pose_with_center(rot([0, 0, 1], 0.5) @ gt["q2"][:3, :3], [2.0, 0.04, 1.0]),  # (4 cm, 0.5)
        "q3": None,  # failed
        # q4 missing
    }
    return est, gt


def test_evaluate_hand_case():
    est, gt = hand_case()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # medians with inf must not warn
        result = ev.evaluate(est, gt)
    assert result.num_queries == 5
    assert result.num_failed == 2
    by_name = {r.name: r for r in result.records}
    assert [r.name for r in result.records] == ["q0", "q1", "q2", "q3", "q4"]
    assert by_name["q0"].status == "ok" and by_name["q0"].t_err == 0.0
    assert by_name["q1"].t_err == pytest.approx(0.015, abs=1e-12)
    assert by_name["q1"].r_err == pytest.approx(1.5, abs=1e-9)
    assert by_name["q2"].t_err == pytest.approx(0.04, abs=1e-12)
    assert by_name["q2"].r_err == pytest.approx(0.5, abs=1e-9)
    assert by_name["q3"].status == "failed" and by_name["q3"].t_err == math.inf
    assert by_name["q4"].status == "missing" and by_name["q4"].r_err == math.inf
    # Medians over all five: sorted t = 0, 0.015, 0.04, inf, inf -> 0.04; r = 0, 0.5, 1.5, inf, inf -> 1.5.
    assert result.median_translation_m == pytest.approx(0.04, abs=1e-12)
    assert result.median_rotation_deg == pytest.approx(1.5, abs=1e-9)
    # Recalls are fractions of all 5 queries, failures included.
    assert result.recall == pytest.approx(
        {
            "1cm_1deg": 1 / 5,  # q0
            "2cm_2deg": 2 / 5,  # q0, q1
            "3cm_3deg": 2 / 5,
            "5cm_5deg": 3 / 5,  # + q2
            "25cm_2deg": 3 / 5,
            "50cm_5deg": 3 / 5,
            "5m_10deg": 3 / 5,
        }
    )


def test_evaluate_matches_by_name_not_order():
    est, gt = hand_case()
    names = list(gt)
    random.Random(0).shuffle(names)
    gt_shuffled = {n: gt[n] for n in names}
    est_names = list(est)
    random.Random(1).shuffle(est_names)
    est_shuffled = {n: est[n] for n in reversed(est_names)}
    assert ev.evaluate(est_shuffled, gt_shuffled) == ev.evaluate(est, gt)


def test_swapped_estimates_are_wrong_not_matched_by_order():
    gt = {"a": pose_with_center(np.eye(3), [0, 0, 0]), "b": pose_with_center(np.eye(3), [1, 0, 0])}
    est = {"a": gt["b"], "b": gt["a"]}
    result = ev.evaluate(est, gt)
    assert [r.t_err for r in result.records] == [1.0, 1.0]


def test_all_failed_gives_inf_medians_and_zero_recall_and_null_json():
    _, gt = hand_case()
    result = ev.evaluate({"q0": None}, gt)
    assert result.num_failed == 5
    assert result.median_translation_m == math.inf and result.median_rotation_deg == math.inf
    assert all(v == 0.0 for v in result.recall.values())
    d = result.to_dict()
    assert d["median_translation_m"] is None and d["median_rotation_deg"] is None
    json.dumps(d, allow_nan=False)


def test_half_failed_median_is_inf_even_count():
    gt = {n: np.eye(4) for n in "abcd"}
    result = ev.evaluate({"a": np.eye(4), "b": np.eye(4)}, gt)  # 0, 0, inf, inf -> (0 + inf) / 2
    assert result.median_translation_m == math.inf
    result = ev.evaluate({"a": np.eye(4), "b": np.eye(4), "c": np.eye(4)}, gt)  # 0, 0, 0, inf -> 0
    assert result.median_translation_m == 0.0


def test_even_count_median_is_the_mean_of_the_middle_two():
    gt = {n: np.eye(4) for n in "abcd"}
    est = {
        n: pose_with_center(np.eye(3), [d, 0, 0]) for n, d in zip("abcd", [0.4, 0.1, 0.2, 0.3], strict=True)
    }
    assert ev.evaluate(est, gt).median_translation_m == pytest.approx(0.25)


def test_extra_estimates_raise_unless_allowed():
    est, gt = hand_case()
    est = {**est, "seq-01/q0": gt["q0"]}
    with pytest.raises(InputError, match="seq-01/q0"):
        ev.evaluate(est, gt)
    result = ev.evaluate(est, gt, allow_extra=True)
    assert result.ignored_names == ["seq-01/q0"]
    assert result.num_queries == 5
    assert result.to_dict()["num_ignored"] == 1


def test_recall_thresholds_are_strict():
    gt = {"a": np.eye(4)}
    exactly_5cm = {"a": pose_with_center(np.eye(3), [0.05, 0.0, 0.0])}
    assert ev.evaluate(exactly_5cm, gt).recall["5cm_5deg"] == 0.0
    just_below = {"a": pose_with_center(np.eye(3), [0.0499999, 0.0, 0.0])}
    assert ev.evaluate(just_below, gt).recall["5cm_5deg"] == 1.0


def test_recall_needs_both_translation_and_rotation():
    gt = {"a": np.eye(4), "b": np.eye(4)}
    est = {
        "a": pose_with_center(rot([0, 0, 1], 3.0), [0.001, 0, 0]),  # 0.1 cm but 3 degrees
        "b": pose_with_center(np.eye(3), [0.3, 0, 0]),  # 0 degrees but 30 cm
    }
    result = ev.evaluate(est, gt)
    assert result.recall["1cm_1deg"] == 0.0
    assert result.recall["3cm_3deg"] == 0.0
    assert result.recall["5cm_5deg"] == 0.5
    assert result.recall["25cm_2deg"] == 0.0
    assert result.recall["50cm_5deg"] == 1.0


def test_scale_multiplies_translation_errors_only():
    est, gt = hand_case()
    plain = ev.evaluate(est, gt)
    scaled = ev.evaluate(est, gt, scale=10.0)
    for a, b in zip(plain.records, scaled.records, strict=True):
        assert b.t_err == pytest.approx(10.0 * a.t_err)
        assert b.r_err == a.r_err
    assert scaled.recall["5cm_5deg"] == 1 / 5  # only q0 (0 error) stays below 5 units / 100 after scaling
    assert scaled.to_dict()["scale"] == 10.0
    for bad in [0.0, -1.0, math.nan, math.inf]:
        with pytest.raises(InputError):
            ev.evaluate(est, gt, scale=bad)


def test_evaluate_rejects_bad_input_naming_the_query():
    _, gt = hand_case()
    with pytest.raises(InputError, match="'q2'"):
        ev.evaluate({"q2": np.eye(3)}, gt)
    with pytest.raises(InputError):
        ev.evaluate({}, {})
    bad_gt = {**gt, "q9": np.diag([2.0, 1.0, 1.0, 1.0])}
    with pytest.raises(InputError):
        ev.evaluate({}, bad_gt)  # a bad ground truth is reported even when the query failed


def test_to_dict_keys_and_json():
    est, gt = hand_case()
    d = ev.evaluate(est, gt).to_dict()
    expected_recall = {"1cm_1deg", "2cm_2deg", "3cm_3deg", "5cm_5deg", "25cm_2deg", "50cm_5deg", "5m_10deg"}
    assert {"num_queries", "num_failed", "median_translation_m", "median_rotation_deg", "recall"} <= set(d)
    assert set(d["recall"]) == expected_recall
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["num_failed"] == 2
    assert isinstance(d["median_translation_m"], float)


def test_from_records_and_success_rate():
    records = [
        ev.QueryRecord("a", 0.01, 1.0, "ok"),
        ev.QueryRecord("b", 0.049, 4.9, "ok"),
        ev.QueryRecord("c", 0.05, 0.1, "ok"),  # not < 0.05
        ev.QueryRecord("d", math.inf, math.inf, "failed"),
    ]
    assert ev.success_rate(records, *ev.LLFF_SUCCESS_THRESHOLDS) == 0.5
    assert ev.success_rate(records, 1.0, 10.0) == 0.75
    result = ev.EvalResult.from_records(records[::-1])
    assert [r.name for r in result.records] == ["a", "b", "c", "d"]
    assert result.num_failed == 1
    with pytest.raises(InputError):
        ev.success_rate([], 0.05, 5.0)
    with pytest.raises(InputError):
        ev.EvalResult.from_records([ev.QueryRecord("a", math.nan, 0.0, "ok")])


# ------------------------------------------------------------------------------------------------ outputs


def test_write_query_csv(tmp_path):
    est, gt = hand_case()
    result = ev.evaluate(est, gt)
    path = tmp_path / "queries.csv"
    ev.write_query_csv(path, result)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["name"] for r in rows] == ["q0", "q1", "q2", "q3", "q4"]
    assert list(rows[0]) == ["name", "status", "t_err", "r_err_deg"]
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "failed", "missing"]
    assert float(rows[1]["t_err"]) == result.records[1].t_err  # full precision
    assert float(rows[3]["t_err"]) == math.inf and rows[4]["r_err_deg"] == "inf"
    assert sorted(p.name for p in tmp_path.iterdir()) == [REGISTRY, "queries.csv"]


def test_markdown_table_side_by_side():
    est, gt = hand_case()
    pnp = ev.evaluate(est, gt)
    refined = ev.evaluate({n: gt[n] for n in gt}, gt)
    table = ev.markdown_table({"PnP": pnp, "refined": refined})
    lines = table.strip().splitlines()
    assert lines[0] == "| metric | PnP | refined |"
    assert lines[1] == "|---|---:|---:|"
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in lines[2:]}
    assert rows["queries"] == ["5", "5"]
    assert rows["failed"] == ["2", "0"]
    assert rows["median translation (cm)"] == ["4.00", "0.00"]
    assert rows["median rotation (°)"] == ["1.50", "0.00"]
    assert rows["recall 2 cm, 2° (%)"] == ["40.0", "100.0"]
    assert rows["recall 5 m, 10° (%)"] == ["60.0", "100.0"]
    assert len(rows) == 4 + len(ev.RECALL_THRESHOLDS)


def test_markdown_table_inf_units_and_success_row():
    _, gt = hand_case()
    failed = ev.evaluate({}, gt)
    table = ev.markdown_table({"none": failed}, translation_unit="units", success=ev.LLFF_SUCCESS_THRESHOLDS)
    assert "| median translation (units) | inf |" in table
    assert "| success (t < 0.05, r < 5°) (%) | 0.0 |" in table
    with pytest.raises(InputError):
        ev.markdown_table({"x": failed}, translation_unit="mm")
    with pytest.raises(InputError):
        ev.markdown_table({})
