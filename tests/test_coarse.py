"""Coarse localization on a six-frame half-size redkitchen map (skipped without the data)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from blas_threads import blas_threads
from redkitchen_frames import AVAILABLE, MISSING_REASON, half_size_frame

from logs import _core
from logs.coarse import CoarseConfig, CoarseLocalizer, _Attempt
from logs.errors import InputError
from logs.evaluate import pose_errors
from logs.features import Features
from logs.retrieval import RetrievalIndex, build_retrieval_index
from logs.sfm import SfmConfig, SparseModel, triangulate

MAP_INDICES = [0, 20, 40, 60, 80, 100]
QUERY_INDICES = [30, 50, 70]

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory):
    images = tmp_path_factory.mktemp("images")
    mapping = [half_size_frame(i, images) for i in MAP_INDICES]
    queries = [half_size_frame(i, images) for i in QUERY_INDICES]
    map_dir = tmp_path_factory.mktemp("map")
    triangulate(mapping, map_dir, SfmConfig(progress=False))
    build_retrieval_index(map_dir)
    return map_dir, mapping, queries


def test_held_out_queries_localize_within_a_few_cm(setup):
    map_dir, _, queries = setup
    localizer = CoarseLocalizer.load(map_dir)
    for query in queries:
        result = localizer.localize_frame(query)
        assert result.status == "ok", (query.name, result.reason, result.detail)
        assert result.reason is None
        t_err, r_err = pose_errors(result.cam_from_world, query.cam_from_world)
        assert t_err < 0.05 and r_err < 2.0, (query.name, t_err, r_err)
        assert result.num_inliers >= 20
        assert len(result.inlier_keypoints) == len(result.inlier_points3d) == result.num_inliers
        assert result.keypoints.shape[1] == 2 and len(result.keypoints) >= result.num_inliers
        assert len(result.retrieved) == 5 and set(result.place) <= set(result.retrieved)
        assert set(result.timings) >= {"features", "retrieval", "clustering", "matching", "pnp", "total"}
        # the inliers reproject within the RANSAC threshold under the returned pose
        pose, k = result.cam_from_world, query.intrinsics
        cam = result.inlier_points3d @ pose[:3, :3].T + pose[:3, 3]
        proj = np.stack([k.fx * cam[:, 0] / cam[:, 2] + k.cx, k.fy * cam[:, 1] / cam[:, 2] + k.cy], axis=1)
        err = np.linalg.norm(proj - result.inlier_keypoints, axis=1)
        assert np.all(err < 12.0)


def test_a_small_map_ranks_every_image_by_its_correspondences(setup):
    map_dir, _, queries = setup
    exhaustive = CoarseLocalizer.load(map_dir).localize_frame(queries[0])
    assert exhaustive.mode == "exhaustive" and exhaustive.path == "place 1"
    assert exhaustive.attempts[0]["images"] == exhaustive.retrieved == exhaustive.place
    retrieval = CoarseLocalizer.load(
        map_dir, replace(CoarseConfig(), exhaustive_max_images=0)
    ).localize_frame(queries[0])
    assert retrieval.mode == "retrieval" and retrieval.ok
    assert pose_errors(exhaustive.cam_from_world, queries[0].cam_from_world)[0] < 0.05


def test_when_no_place_gives_a_pose_the_images_are_tried_one_by_one(setup, monkeypatch):
    """PnP failing on every multi-image place (forced here; it happens with wrong places) falls back to the
    ranked images alone, in order, and reports which one gave the pose."""
    map_dir, _, queries = setup
    real = CoarseLocalizer._try_place

    def places_fail(self, cache, place, camera, timings):
        if len(place) > 1:
            return _Attempt("pnp_failed", "forced", num_correspondences=1)
        return real(self, cache, place, camera, timings)

    monkeypatch.setattr(CoarseLocalizer, "_try_place", places_fail)
    result = CoarseLocalizer.load(map_dir).localize_frame(queries[0])
    assert result.ok and result.path == "image 1", result.attempts
    # The search stops at the first image that gives a pose (no second opinion by default).
    assert [a["try"] for a in result.attempts] == ["place 1", "image 1"]
    checked = CoarseLocalizer.load(map_dir, replace(CoarseConfig(), second_opinion=True)).localize_frame(
        queries[0]
    )
    assert [a["try"] for a in checked.attempts] == ["place 1", "image 1", "second opinion"]
    assert checked.second_opinion is not None and result.second_opinion is None
    assert result.attempts[0]["reason"] == "pnp_failed" and result.attempts[1]["reason"] is None
    assert result.place == [result.retrieved[0]]
    assert pose_errors(result.cam_from_world, queries[0].cam_from_world)[0] < 0.1


def test_the_query_is_matched_on_one_blas_thread(setup, monkeypatch):
    # Idle multi-threaded BLAS workers would spin beside the refinement that follows the matching.
    import logs.coarse

    seen: list[int] = []
    original = logs.coarse.match_mutual_nn

    def recording(*args, **kwargs):
        seen.extend(blas_threads())
        return original(*args, **kwargs)

    monkeypatch.setattr(logs.coarse, "match_mutual_nn", recording)
    map_dir, _, queries = setup
    assert CoarseLocalizer.load(map_dir).localize_frame(queries[0]).status == "ok"
    assert seen and set(seen) == {1}


def test_textureless_query_fails_cleanly(setup):
    map_dir, _, queries = setup
    localizer = CoarseLocalizer.load(map_dir)
    result = localizer.localize(np.full((240, 320), 0.5, np.float32), queries[0].intrinsics)
    assert result.status == "failed" and not result.ok
    assert result.reason == "no_matches" and result.detail
    assert result.cam_from_world is None and result.num_inliers == 0
    assert len(result.keypoints) == 0 and len(result.inlier_keypoints) == 0


def test_failure_reasons_name_the_stage(setup):
    map_dir, _, queries = setup
    too_few = CoarseLocalizer.load(map_dir, replace(CoarseConfig(), min_correspondences=10**6))
    result = too_few.localize_frame(queries[1])
    assert (result.status, result.reason, result.cam_from_world) == ("failed", "too_few_2d3d", None)
    no_pose = CoarseLocalizer.load(map_dir, replace(CoarseConfig(), min_inliers=10**6))
    result = no_pose.localize_frame(queries[1])
    assert (result.status, result.reason, result.cam_from_world) == ("failed", "pnp_failed", None)


@pytest.mark.parametrize("threads", [1, 3])
def test_localization_is_deterministic_whatever_the_thread_count(setup, threads):
    # The mapping images are matched on the core's threads at once (one image per thread).
    map_dir, _, queries = setup
    a = CoarseLocalizer.load(map_dir).localize_frame(queries[0])
    previous = _core.set_num_threads(threads)
    try:
        b = CoarseLocalizer.load(map_dir).localize_frame(queries[0])
    finally:
        _core.set_num_threads(previous)
    np.testing.assert_array_equal(a.cam_from_world, b.cam_from_world)
    assert a.retrieved == b.retrieved and a.num_inliers == b.num_inliers
    np.testing.assert_array_equal(a.inlier_keypoints, b.inlier_keypoints)
    assert a.attempts == b.attempts


def test_query_size_must_match_intrinsics(setup):
    map_dir, _, queries = setup
    with pytest.raises(InputError):
        CoarseLocalizer.load(map_dir).localize(np.zeros((100, 100), np.float32), queries[0].intrinsics)


def test_covisibility_clusters_follow_shared_points():
    # (point, image) observations: point 0 -> images {0, 1}; 1 -> {1, 2}; 2 -> {3, 4}; 3 -> {4}; 4 -> {5};
    # image 6 sees nothing. Places: {0, 1, 2} (chained through 1), {3, 4}, {5}, {6}.
    point_image = [(0, 0), (0, 1), (1, 1), (1, 2), (2, 3), (2, 4), (3, 4), (4, 5)]
    model = SparseModel(
        image_names=[f"i{n}" for n in range(7)],
        points=np.zeros((5, 3)),
        colors=np.zeros((5, 3), np.uint8),
        errors=np.zeros(5),
        track_point=np.array([p for p, _ in point_image]),
        track_image=np.array([i for _, i in point_image]),
        track_keypoint=np.zeros(len(point_image), np.int64),
    )
    one = Features(
        np.zeros((1, 2), np.float32),
        np.ones(1, np.float32),
        np.zeros(1, np.float32),
        np.zeros((1, 128), np.uint8),
    )
    features = {name: one for name in model.image_names}
    index = RetrievalIndex(model.image_names, np.zeros((1, 128), np.float32), np.zeros((7, 128), np.float32))
    localizer = CoarseLocalizer(model, features, index)
    assert localizer.covisibility_clusters([3, 0, 6, 2, 4, 1, 5]) == [[0, 2, 1], [3, 4], [6], [5]]
    assert localizer.covisibility_clusters([0, 2]) == [[0], [2]]  # linked only through image 1
