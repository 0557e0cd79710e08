"""`logs localize` on the tiny real map (conftest `world`): dataset and folder queries, the pose file and the
diagnostics records, the CLI, and the localize → eval round trip."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from blas_threads import blas_threads
from tiny_map import AVAILABLE, MISSING_REASON, QUERIES

from logs import cli
from logs.diagnostics import FORMAT as DIAGNOSTICS_FORMAT
from logs.eval_inputs import load_diagnostics
from logs.evaluate import pose_errors
from logs.localize import LocalizeConfig, Localizer, query_frames_from_dataset
from logs.poses import read_poses

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)
ACCEPT_ALL = ["--min-confidence", "0"]  # the tiny map's poses are uncertain at the default threshold


@pytest.fixture(scope="module")
def localized(world, tmp_path_factory):
    """The dataset's queries localized through the CLI (refined with Gauss-Newton). The tiny map's poses are
    centimetres off and `uncertain` at the default threshold (tests/test_confidence.py tests that): these tests
    are about the pose file and the records, so every pose is accepted."""
    out = tmp_path_factory.mktemp("localized")
    poses, diag = out / "poses.txt", out / "diag.json"
    argv = ["localize", world.map_dir, "--dataset", world.dataset, "--format", "7scenes", *ACCEPT_ALL]
    assert cli.main([str(a) for a in [*argv, "--out", poses, "--diagnostics", diag]]) == 0
    return poses, diag


def test_the_dataset_queries_get_a_pose_line_and_a_record_each(world, localized):
    poses, diag = localized
    estimates = read_poses(poses)
    document = json.loads(diag.read_text())
    assert (
        document["format"] == DIAGNOSTICS_FORMAT
        and document["settings"]["config"]["refiner"] == "gauss-newton"
    )
    records = document["queries"]
    assert [r["name"] for r in records] == QUERIES
    ok = [r for r in records if r["status"] == "ok"]
    assert sorted(estimates) == sorted(r["name"] for r in ok) and ok, records
    truth = {
        f.name: f.cam_from_world
        for f in query_frames_from_dataset(world.dataset, "7scenes", None, Localizer(world.map_dir).info)
    }
    for r in ok:
        np.testing.assert_allclose(np.asarray(r["cam_from_world"]), estimates[r["name"]], atol=1e-12)
        assert r["coarse_mode"] == "exhaustive" and r["coarse_path"] == "place 1" and r["num_inliers"] >= 6
        assert r["refinement"]["alignment"]["applied"] in (True, False) and "iterations" in r["refinement"]
        assert set(r["timings"]) >= {"coarse_features", "coarse_matching", "coarse_pnp", "refine", "total"}
        t_err, r_err = pose_errors(estimates[r["name"]], truth[r["name"]])
        assert t_err < 0.3 and r_err < 10.0, (r["name"], t_err, r_err)  # a 30-iteration map at 80x60


def test_localize_then_eval_reads_the_same_records(world, localized, tmp_path):
    poses, diag = localized
    metrics = tmp_path / "metrics.json"
    argv = [
        "eval",
        poses,
        "--gt",
        world.dataset,
        "--format",
        "7scenes",
        "--diagnostics",
        diag,
        "--json",
        metrics,
    ]
    assert cli.main([str(a) for a in argv]) == 0
    summary = json.loads(metrics.read_text())
    assert summary["num_queries"] == len(QUERIES) and summary["coarse"]["num_queries"] == len(QUERIES)
    assert summary["status_counts"] == {"ok": len(read_poses(poses))}
    assert set(summary["timings"]["median_s"]) >= {"coarse_pnp", "refine", "total"}
    records = load_diagnostics(diag).records
    assert sorted(records) == QUERIES and all("coarse_cam_from_world" in r for r in records.values())


def test_a_folder_of_query_images_and_a_query_list(world, tmp_path):
    images = tmp_path / "queries"
    images.mkdir()
    for name in QUERIES:
        shutil.copy(world.dataset / f"{name}.color.jpg", images / f"{name}.jpg")
    out = tmp_path / "p.txt"
    argv = [
        "localize",
        world.map_dir,
        "--images",
        images,
        "--intrinsics",
        "525 525 320 240",
        "--out",
        out,
        "--no-refine",
        *ACCEPT_ALL,
    ]
    assert cli.main([str(a) for a in argv]) == 0
    assert sorted(read_poses(out)) == QUERIES
    listed = tmp_path / "list.txt"
    listed.write_text(f"# one query\n{QUERIES[1]}.color.jpg\n")
    argv = [
        "localize",
        world.map_dir,
        "--dataset",
        world.dataset,
        "--format",
        "7scenes",
        "--query-list",
        listed,
    ]
    assert cli.main([str(a) for a in [*argv, "--out", out, "--no-refine", *ACCEPT_ALL]]) == 0
    assert sorted(read_poses(out)) == [QUERIES[1]]


def test_no_refine_records_the_pnp_pose_and_no_refinement(world):
    localizer = Localizer(world.map_dir, LocalizeConfig(refine=False, min_confidence=0.0))
    frame = query_frames_from_dataset(world.dataset, "7scenes", None, localizer.info)[0]
    result = localizer.localize_frame(frame)
    record = result.record()
    assert record["status"] == "ok" and "refinement" not in record
    np.testing.assert_array_equal(record["cam_from_world"], record["coarse_cam_from_world"])


def test_a_query_runs_with_numpys_blas_on_one_thread_and_restores_it(world, monkeypatch):
    localizer = Localizer(world.map_dir, LocalizeConfig(refine=False, min_confidence=0.0))
    frame = query_frames_from_dataset(world.dataset, "7scenes", None, localizer.info)[0]
    before = blas_threads()
    assert before, "numpy's BLAS is not visible to threadpoolctl"
    seen: list[list[int]] = []
    localize = localizer._localize_frame

    def recording(frame):
        seen.append(blas_threads())
        return localize(frame)

    monkeypatch.setattr(localizer, "_localize_frame", recording)
    assert localizer.localize_frame(frame).record()["status"] == "ok"
    assert seen == [[1] * len(before)]
    assert blas_threads() == before


def test_a_query_without_texture_fails_with_its_reason_and_gets_no_pose_line(world, tmp_path):
    import cv2

    images = tmp_path / "queries"
    images.mkdir()
    cv2.imwrite(str(images / "blank.png"), np.full((480, 640, 3), 128, np.uint8))
    shutil.copy(world.dataset / f"{QUERIES[0]}.color.jpg", images / "good.jpg")
    out, diag = tmp_path / "p.txt", tmp_path / "d.json"
    argv = ["localize", world.map_dir, "--images", images, "--intrinsics", "525 525 320 240", "--out", out]
    argv += ACCEPT_ALL
    assert cli.main([str(a) for a in [*argv, "--diagnostics", diag]]) == 0
    records = {r["name"]: r for r in json.loads(diag.read_text())["queries"]}
    assert records["blank"]["status"] == "failed" and records["blank"]["reason"] == "no_matches"
    assert records["blank"]["cam_from_world"] is None
    assert sorted(read_poses(out)) == ["good"]
