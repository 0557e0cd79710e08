"""The confidence of a localized pose and the `uncertain` status: the model, the pose file, `eval`, the report,
and wrong starts on a real few-shot map (a mirrored scene, another scene, an untextured image)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from logs import cli
from logs.confidence import DEFAULT_MIN_CONFIDENCE, Evidence, confidence
from logs.datasets import load_dataset
from logs.datasets.base import Frame
from logs.evaluate import pose_errors
from logs.localize import Localizer, QueryResult, ResultWriter
from logs.poses import read_poses, write_poses
from logs.report import confidence_curve
from logs.status import STATUS_FAILED, STATUS_OK, STATUS_UNCERTAIN

FERN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "llff-fern" / "images_8"


def evidence(**changes: float) -> Evidence:
    """The evidence of a well-localized query (many spread inliers, agreeing opinions, edges that line up)."""
    base = dict(
        inliers=400,
        inlier_ratio=0.6,
        spread=0.9,
        refine_shift_m=0.01,
        refine_shift_deg=0.3,
        second_shift_m=0.01,
        second_shift_deg=0.3,
        gradient_ncc=0.6,
        coverage=0.95,
        accepted=True,
        sigma_t_m=0.002,
    )
    return Evidence(**(base | changes))


def test_consistent_evidence_is_confident_and_contradicted_evidence_is_not():
    good = confidence(evidence())
    assert 0.0 <= good <= 1.0 and good >= DEFAULT_MIN_CONFIDENCE
    # Edges that do not line up, refinement moving the pose far, few inliers in one corner: each lowers it.
    assert confidence(evidence(gradient_ncc=0.05)) < good
    assert confidence(evidence(refine_shift_m=0.3)) < good
    assert confidence(evidence(inlier_ratio=0.1, spread=0.2)) < good
    weak = evidence(inliers=12, inlier_ratio=0.1, spread=0.1, second_shift_m=math.inf, gradient_ncc=0.05)
    assert confidence(weak) < DEFAULT_MIN_CONFIDENCE


def test_confidence_curve_gives_precision_and_recall_per_threshold():
    thresholds, precision, recall = confidence_curve([0.9, 0.8, 0.3, 0.1], [True, False, True, False])
    np.testing.assert_array_equal(thresholds, [0.9, 0.8, 0.3, 0.1])
    np.testing.assert_allclose(precision, [1.0, 0.5, 2 / 3, 0.5])
    np.testing.assert_allclose(recall, [0.5, 0.5, 1.0, 1.0])


def _result(name: str, status: str, x: float) -> QueryResult:
    pose = np.eye(4)
    pose[0, 3] = x
    return QueryResult(name, status, None, pose, None, None, {"total": 0.1}, None, 0.5)


def test_uncertain_poses_stay_out_of_the_pose_file_unless_kept(tmp_path):
    names = ["a", "b", "c"]
    for keep, expected in ((False, ["a"]), (True, ["a", "b"])):
        out, diag = tmp_path / f"poses-{keep}.txt", tmp_path / f"diag-{keep}.json"
        writer = ResultWriter(out, diag, {"config": {}}, names, keep_uncertain=keep)
        writer.add(_result("a", STATUS_OK, 0.0))
        writer.add(_result("b", STATUS_UNCERTAIN, 1.0))
        writer.add(QueryResult("c", STATUS_FAILED, "no_matches", None, None, None, {}, confidence=0.0))
        writer.flush()
        assert sorted(read_poses(out)) == expected
        records = {r["name"]: r for r in json.loads(diag.read_text())["queries"]}
        assert records["b"]["status"] == STATUS_UNCERTAIN and records["b"]["cam_from_world"] is not None
        assert records["b"]["confidence"] == 0.5


def test_the_writer_waits_while_rewriting_is_dear_and_flush_writes_what_it_left(tmp_path):
    out, diag = tmp_path / "poses.txt", tmp_path / "diag.json"
    writer = ResultWriter(out, diag, {"config": {}}, ["a", "b", "c"])
    writer.add(_result("a", STATUS_OK, 0.0))  # the first rewrite is always due
    assert sorted(read_poses(out)) == ["a"]
    writer.write_every_cost = 1e12  # as if a rewrite cost far more than the time a query takes
    writer.add(_result("b", STATUS_OK, 1.0))
    writer.add(_result("c", STATUS_OK, 2.0))
    assert sorted(read_poses(out)) == ["a"], "not rewritten after every query"
    assert [r["name"] for r in json.loads(diag.read_text())["queries"]] == ["a"]
    writer.flush()
    assert sorted(read_poses(out)) == ["a", "b", "c"]
    assert [r["name"] for r in json.loads(diag.read_text())["queries"]] == ["a", "b", "c"]
    writer.write_every_cost = 0.0  # cheap rewrites: after every query, as on batches of a few hundred
    writer.add(_result("c", STATUS_OK, 3.0))
    assert read_poses(out)["c"][0, 3] == 3.0


def test_eval_counts_an_uncertain_pose_as_a_failure_unless_accepted(tmp_path):
    truth = {"a": np.eye(4), "b": np.eye(4)}
    gt, poses, diag = tmp_path / "gt.txt", tmp_path / "poses.txt", tmp_path / "diag.json"
    write_poses(gt, truth)
    write_poses(poses, truth)  # as written with --keep-uncertain
    records = [
        {"name": "a", "status": STATUS_OK, "confidence": 0.99, "cam_from_world": np.eye(4).tolist()},
        {"name": "b", "status": STATUS_UNCERTAIN, "confidence": 0.2, "cam_from_world": np.eye(4).tolist()},
    ]
    diag.write_text(json.dumps({"queries": records, "settings": {"config": {"min_confidence": 0.5}}}))
    for flag, failed in (([], 1), (["--accept-uncertain"], 0)):
        summary = tmp_path / f"summary{len(flag)}.json"
        argv = ["eval", poses, "--gt", gt, "--diagnostics", diag, "--json", summary, *flag]
        assert cli.main([str(a) for a in argv]) == 0
        assert json.loads(summary.read_text())["num_failed"] == failed
    report = tmp_path / "report"
    argv = ["eval", poses, "--gt", gt, "--diagnostics", diag, "--report", report, "--overlays", "0"]
    assert cli.main([str(a) for a in argv]) == 0
    page = (report / "index.html").read_text()
    assert (report / "confidence.png").stat().st_size > 0 and "1 uncertain queries" in page


# ----------------------------------------------------------------------------------------------------------
# Wrong starts on a real few-shot map
# ----------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def localizer(small_map):
    return Localizer(small_map[0])


def _image_frame(path: Path, image: np.ndarray, like: Frame) -> Frame:
    cv2.imwrite(str(path), image)
    return Frame(path.stem, path, like.intrinsics, like.cam_from_world)


def test_correct_poses_stay_ok_and_wrong_starts_end_uncertain_or_failed(small_map, localizer, tmp_path):
    _, info = small_map
    dataset = load_dataset(info.dataset_path, info.dataset_format).by_name()
    queries = [dataset[name] for name in info.query_names[::4]]
    good = 0
    for frame in queries:
        result = localizer.localize_frame(frame)
        if result.cam_from_world is None:
            continue
        t_err, r_err = pose_errors(result.cam_from_world, frame.cam_from_world)
        if t_err < 0.05 and r_err < 5.0:
            good += 1
            assert result.status == STATUS_OK, (frame.name, result.confidence, result.evidence)
        if t_err > 0.25 or r_err > 5.0:
            assert result.status != STATUS_OK, (frame.name, t_err, r_err, result.confidence)
    assert good >= 1, "no query of the few-shot map is within 5 cm, 5 degrees"

    like = queries[0]
    image = cv2.imread(str(like.image_path))
    wrong = {
        "mirrored": _image_frame(tmp_path / "mirrored.png", np.ascontiguousarray(image[:, ::-1]), like),
        "untextured": _image_frame(tmp_path / "untextured.png", np.full_like(image, 128), like),
    }
    if FERN.is_dir():  # a photo of another place, at the query camera's size
        fern = cv2.resize(cv2.imread(str(sorted(FERN.glob("*.png"))[0])), image.shape[1::-1])
        wrong["another scene"] = _image_frame(tmp_path / "fern.png", fern, like)
    for what, frame in wrong.items():
        result = localizer.localize_frame(frame)
        assert result.status in (STATUS_UNCERTAIN, STATUS_FAILED), (what, result.confidence, result.evidence)
    assert localizer.localize_frame(wrong["untextured"]).status == STATUS_FAILED
