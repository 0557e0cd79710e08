"""Coarse localization: image ranking, places, SIFT matching, 2D-3D lifting, PnP-RANSAC with fallbacks.

Contract of `CoarseLocalizer.localize(image, intrinsics)`:
1. SIFT of the query (grey ``[H, W]``, same pixel convention as the map: centres at +0.5).
2. Which mapping images to match, by the map's size (``exhaustive_max_images``, default 30):
   - **small maps** (few-shot: at most ``exhaustive_max_images`` images): the query is matched against every
     mapping image and the images are ranked by their number of 2D-3D correspondences (verified matches whose
     mapping keypoint has a triangulated point); the first place is the ``top_k`` best-ranked images pooled
     (mode ``"exhaustive"``). A global descriptor over ten images ranks them poorly; matching them all costs
     about 20 ms an image.
   - **larger maps**: the ``top_k`` mapping images by VLAD cosine similarity (`logs.retrieval`), grouped by
     covisibility (hloc semantics: retrieved images sharing at least ``min_covisible_points`` 3D points,
     directly or through other retrieved images, form a place); places are tried in order of size (most
     retrieved images first; ties by best retrieval rank) and the one whose pose has the most inliers wins
     (mode ``"retrieval"``).
3. Matching (`match_mutual_nn`, once per query and mapping image; the images to be matched on the core's
   threads at once, each on one BLAS thread so that no idle BLAS worker spins beside the refinement that follows:
   `single_threaded_blas`): each match whose mapping keypoint has a
   triangulated point gives a 2D-3D correspondence (duplicates removed; with ``match_triangulated_only`` the
   query is matched only to those keypoints: faster, ratio test against fewer competitors). PnP-RANSAC with
   ``ransac_max_error`` px (12, the authors' value) and non-linear refinement on the inliers
   (`pycolmap.estimate_and_refine_absolute_pose`, fixed seed, focal length fixed).
4. **Fallbacks**: when no place gives a pose, the ranked (or retrieved) images are tried one by one, in rank
   order, and the first that gives a pose is taken. ``path`` says which attempt gave the pose
   (``"place 1"``, ``"place 2"``, ``"image 3"`` = the third-ranked image alone) and ``attempts`` lists every try.
   With ``second_opinion`` (off by default) a second pose is then solved from the ranked images without the
   winner's leading image, so a pose that only one image supports can be told from one that several agree on
   (`logs.confidence` records how far apart they are).
5. Inliers are the correspondences that lie in front of the camera and reproject within ``ransac_max_error``
   px under the refined pose (recounted after refinement, so every reported inlier satisfies this). A pose
   needs at least ``min_inliers`` inliers.
The result is never a fallback pose: on failure ``status == "failed"``, ``cam_from_world is None`` and
``reason`` is one of ``"no_matches"`` (no query keypoint matched any tried image), ``"too_few_2d3d"``
(fewer than ``min_correspondences`` 2D-3D correspondences in every attempt) or ``"pnp_failed"`` (RANSAC found
no pose with ``min_inliers`` inliers); ``detail`` says more. When attempts fail differently, the reason of the
one that got furthest is reported. Timings are seconds per stage.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pycolmap

from . import _core
from .datasets.base import Frame, Intrinsics
from .errors import InputError
from .features import (
    Features,
    SiftConfig,
    extract_sift,
    match_mutual_nn,
    read_grey,
    single_threaded_blas,
)
from .retrieval import RetrievalIndex
from .sfm import SparseModel, colmap_camera, matrix_from_rigid3d

if TYPE_CHECKING:
    from .mapdir import Map

STATUS_OK = "ok"
STATUS_FAILED = "failed"
REASON_NO_MATCHES = "no_matches"
REASON_TOO_FEW_2D3D = "too_few_2d3d"
REASON_PNP_FAILED = "pnp_failed"
_REASON_RANK = {REASON_NO_MATCHES: 0, REASON_TOO_FEW_2D3D: 1, REASON_PNP_FAILED: 2}


@dataclass(frozen=True)
class CoarseConfig:
    """Settings of the coarse localizer."""

    # The query's SIFT at its own resolution (COLMAP's default first octave -1 doubles the image first: 4x the
    # pixels). Chosen on the validation queries of redkitchen (scripts/bench_localize.py, docs/benchmarks.md):
    # SIFT 0.27 -> 0.08 s per 640x480 query, matching 4x faster, PnP as accurate or better on the 10- and
    # 50-frame maps. The map's own features keep the default (`logs.sfm`).
    sift: SiftConfig = field(default_factory=lambda: SiftConfig(first_octave=0))
    top_k: int = 5  # retrieved (or best-ranked) mapping images (paper: 5-13)
    # Maps with at most this many images match the query against all of them (few-shot); larger ones retrieve.
    exhaustive_max_images: int = 30
    # Also solve PnP without the winner's leading image: a check the confidence model was offered and gave no
    # weight (docs/benchmarks.md), so it is off by default; the evidence records it when on.
    second_opinion: bool = False
    min_covisible_points: int = 1  # shared 3D points that link two retrieved images into one place
    ratio: float = 0.8  # ratio test on descriptor angles
    match_triangulated_only: bool = False  # match only mapping keypoints with a 3D point (faster)
    ransac_max_error: float = 12.0  # px
    ransac_min_inlier_ratio: float = 0.01  # bounds the RANSAC trial count from below the true inlier ratio
    min_correspondences: int = 6  # 2D-3D pairs needed to try PnP
    min_inliers: int = 6  # PnP inliers needed to accept a pose
    seed: int = 0


@dataclass
class CoarseResult:
    """What the coarse localizer found for one query (see the module docstring)."""

    status: str  # "ok" or "failed"
    reason: str | None  # None when ok; "no_matches" | "too_few_2d3d" | "pnp_failed"
    detail: str
    cam_from_world: np.ndarray | None  # [4, 4] float64 when ok
    num_inliers: int
    num_correspondences: int  # 2D-3D pairs of the chosen (or last tried) place
    retrieved: list[str]  # top-k mapping image names, best first
    place: list[str]  # mapping images of the place that gave the pose (empty when failed)
    keypoints: np.ndarray  # [N, 2] float32, all query keypoints
    inlier_keypoints: np.ndarray  # [M, 2] float64, query 2D points of the PnP inliers
    inlier_points3d: np.ndarray  # [M, 3] float64, their 3D points (world)
    timings: dict[str, float]  # seconds: features, retrieval, clustering, matching, pnp, total
    mode: str = "retrieval"  # "exhaustive" (small map: every image matched and ranked) or "retrieval"
    path: str | None = None  # which attempt gave the pose: "place K" or "image K" (rank K); None when failed
    attempts: list[dict] = field(default_factory=list)  # every try: images, reason (None = pose), inliers
    # [4, 4] PnP pose from the ranked images without the winner's leading one (`CoarseConfig.second_opinion`),
    # None when they give none: a check of the pose, not a result
    second_opinion: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK


@dataclass
class _Attempt:
    reason: str | None
    detail: str
    num_correspondences: int = 0
    pose: np.ndarray | None = None
    inlier_keypoints: np.ndarray | None = None
    inlier_points3d: np.ndarray | None = None
    num_inliers: int = 0


class CoarseLocalizer:
    """Localizes query images against a map directory (sparse model, features, retrieval index)."""

    def __init__(
        self,
        model: SparseModel,
        features: dict[str, Features],
        index: RetrievalIndex,
        config: CoarseConfig | None = None,
    ) -> None:
        self.config = config or CoarseConfig()
        if self.config.top_k < 1:
            raise InputError(f"top_k must be at least 1, got {self.config.top_k}")
        missing = [n for n in model.image_names if n not in features]
        if missing:
            raise InputError(f"features missing for {len(missing)} mapping images, e.g. {missing[0]!r}")
        self.model = model
        self.features = features
        self.index = index
        self._image_index = {name: i for i, name in enumerate(model.image_names)}
        unknown = [n for n in index.names if n not in self._image_index]
        if unknown:
            raise InputError(
                f"retrieval index names {len(unknown)} images not in the model, e.g. {unknown[0]!r}"
            )
        self._point_of_keypoint = model.point_of_keypoint([len(features[n]) for n in model.image_names])
        self._points_of_image = model.points_of_images()
        # The matching threads, kept from query to query (starting them took 5 ms a query).
        self._pool: tuple[int, ThreadPoolExecutor] | None = None

    def matching_pool(self, workers: int) -> ThreadPoolExecutor:
        """A pool of ``workers`` threads for matching, made again when the core's thread count changed."""
        if self._pool is None or self._pool[0] != workers:
            if self._pool is not None:
                self._pool[1].shutdown()
            self._pool = (workers, ThreadPoolExecutor(max_workers=workers, thread_name_prefix="logs-match"))
        return self._pool[1]

    @staticmethod
    def load(map_dir: str | os.PathLike[str], config: CoarseConfig | None = None) -> CoarseLocalizer:
        """Load ``sparse/``, ``features.npz`` and ``retrieval.npz`` from a map directory (or a folder with just
        those parts)."""
        from .mapdir import Map

        return CoarseLocalizer.from_map(Map.parts(map_dir), config)

    @staticmethod
    def from_map(map_: Map, config: CoarseConfig | None = None) -> CoarseLocalizer:
        """The coarse localizer of a loaded `Map` (its sparse model, features and retrieval index)."""
        return CoarseLocalizer(map_.sparse_model(), map_.features(), map_.retrieval(), config)

    def localize_frame(self, frame: Frame) -> CoarseResult:
        """`localize` the frame's image with its intrinsics (its pose is not used)."""
        return self.localize(read_grey(frame.image_path), frame.intrinsics)

    def localize(self, image: np.ndarray, intrinsics: Intrinsics) -> CoarseResult:
        """Coarse pose of a grey query image ``[H, W]`` (float in [0, 1] or uint8)."""
        cfg = self.config
        image = np.asarray(image)
        if image.ndim != 2:
            raise InputError(f"query must be a grey [H, W] image, got shape {image.shape}")
        if (image.shape[1], image.shape[0]) != (intrinsics.width, intrinsics.height):
            raise InputError(
                f"query is {image.shape[1]}x{image.shape[0]} but intrinsics say {intrinsics.width}x{intrinsics.height}"
            )
        timings: dict[str, float] = {"matching": 0.0, "pnp": 0.0}
        t_start = time.perf_counter()
        # The extractor's scale space (27 MB) is not kept: the refinement that follows a query is the batch's
        # memory peak. Making it again costs about 13 ms a query, its pages faulted in anew.
        query = extract_sift(image, cfg.sift, keep_extractor=False)
        timings["features"] = time.perf_counter() - t_start
        cache = _Correspondences(self, query, timings)
        names = self.model.image_names

        t0 = time.perf_counter()
        mode = "exhaustive" if len(names) <= cfg.exhaustive_max_images else "retrieval"
        if mode == "exhaustive":
            cache.prefetch(range(len(names)))
            counts = np.array([len(cache.of(i)) for i in range(len(names))])
            ranked = [int(i) for i in np.argsort(-counts, kind="stable") if counts[i] > 0]
            retrieved = [names[i] for i in ranked[: cfg.top_k]]
            places = [ranked[: cfg.top_k]] if ranked else []
            timings["retrieval"] = time.perf_counter() - t0 - timings["matching"]
            timings["clustering"] = 0.0
        else:
            retrieved, _ = self.index.query(query.descriptors, min(cfg.top_k, len(self.index.names)))
            ranked = [self._image_index[n] for n in retrieved]
            timings["retrieval"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            places = self.covisibility_clusters(ranked)
            timings["clustering"] = time.perf_counter() - t0
            cache.prefetch(ranked)  # every place is tried, so every retrieved image is matched

        camera = colmap_camera(intrinsics)
        best: _Attempt | None = None
        best_place: list[int] = []
        path = None
        attempts: list[dict] = []
        worst_failure: _Attempt | None = None

        def record(attempt: _Attempt, images: list[int], label: str) -> None:
            nonlocal worst_failure
            attempts.append(
                {
                    "try": label,
                    "images": [names[i] for i in images],
                    "reason": attempt.reason,
                    "inliers": attempt.num_inliers,
                }
            )
            if attempt.reason is not None and (
                worst_failure is None or _REASON_RANK[attempt.reason] > _REASON_RANK[worst_failure.reason]
            ):
                worst_failure = attempt

        for k, place in enumerate(places, start=1):
            attempt = self._try_place(cache, place, camera, timings)
            record(attempt, place, f"place {k}")
            if attempt.reason is None and (best is None or attempt.num_inliers > best.num_inliers):
                best, best_place, path = attempt, place, f"place {k}"
        if best is None:  # no place gave a pose: each image alone, in rank order, until one does
            tried = {tuple(place) for place in places}
            for k, image in enumerate(ranked, start=1):
                if (image,) in tried:
                    continue
                attempt = self._try_place(cache, [image], camera, timings)
                record(attempt, [image], f"image {k}")
                if attempt.reason is None:
                    best, best_place, path = attempt, [image], f"image {k}"
                    break
        second = None
        if best is not None and cfg.second_opinion:
            # A pose from the ranked images the winner did not lead with: the best-ranked one left out of
            # the winning place (of several images), or the next ones after a single image.
            others = [i for i in ranked if i != best_place[0]][: max(len(best_place) - 1, 1)]
            if others:
                attempt = self._try_place(cache, others, camera, timings)
                second = attempt.pose
                attempts.append(
                    {
                        "try": "second opinion",
                        "images": [names[i] for i in others],
                        "reason": attempt.reason,
                        "inliers": attempt.num_inliers,
                    }
                )
        timings["total"] = time.perf_counter() - t_start

        common = {"retrieved": retrieved, "keypoints": query.keypoints, "timings": timings, "mode": mode}
        if best is None:
            failure = worst_failure or _Attempt(REASON_NO_MATCHES, "no mapping image matched the query")
            return CoarseResult(
                status=STATUS_FAILED,
                reason=failure.reason,
                detail=failure.detail,
                cam_from_world=None,
                num_inliers=failure.num_inliers,
                num_correspondences=failure.num_correspondences,
                place=[],
                inlier_keypoints=np.zeros((0, 2)),
                inlier_points3d=np.zeros((0, 3)),
                attempts=attempts,
                **common,
            )
        return CoarseResult(
            status=STATUS_OK,
            reason=None,
            detail=best.detail,
            cam_from_world=best.pose,
            num_inliers=best.num_inliers,
            num_correspondences=best.num_correspondences,
            place=[names[i] for i in best_place],
            inlier_keypoints=best.inlier_keypoints,
            inlier_points3d=best.inlier_points3d,
            path=path,
            attempts=attempts,
            second_opinion=second,
            **common,
        )

    def covisibility_clusters(self, image_indices: list[int]) -> list[list[int]]:
        """Group images (indices into the model, in retrieval order) into places; largest place first."""
        remaining = list(dict.fromkeys(image_indices))
        rank = {image: r for r, image in enumerate(remaining)}
        clusters: list[list[int]] = []
        visited: set[int] = set()
        for seed in remaining:
            if seed in visited:
                continue
            cluster: list[int] = []
            stack = [seed]
            visited.add(seed)
            while stack:
                current = stack.pop()
                cluster.append(current)
                for other in remaining:
                    if (
                        other not in visited
                        and self._num_shared_points(current, other) >= self.config.min_covisible_points
                    ):
                        visited.add(other)
                        stack.append(other)
            clusters.append(sorted(cluster, key=rank.__getitem__))
        clusters.sort(key=lambda c: (-len(c), rank[c[0]]))
        return clusters

    def _num_shared_points(self, a: int, b: int) -> int:
        return int(
            np.intersect1d(self._points_of_image[a], self._points_of_image[b], assume_unique=True).size
        )

    def _try_place(
        self, cache: _Correspondences, place: list[int], camera: pycolmap.Camera, timings: dict[str, float]
    ) -> _Attempt:
        cfg = self.config
        query = cache.query
        pairs = [cache.of(image) for image in place]
        num_matches = sum(cache.num_matches[image] for image in place)
        correspondences = np.unique(np.concatenate(pairs), axis=0) if pairs else np.zeros((0, 2), np.int64)
        count = len(correspondences)
        if num_matches == 0:
            return _Attempt(REASON_NO_MATCHES, f"no query keypoint matched the {len(place)} place images")
        if count < cfg.min_correspondences:
            return _Attempt(
                REASON_TOO_FEW_2D3D,
                f"{count} 2D-3D correspondences from {num_matches} matches (need {cfg.min_correspondences})",
                num_correspondences=count,
            )

        t0 = time.perf_counter()
        points2d = query.keypoints[correspondences[:, 0]].astype(np.float64)
        points3d = self.model.points[correspondences[:, 1]]
        pose, ransac_inliers, mask = pnp_ransac(
            points2d, points3d, camera, cfg.ransac_max_error, cfg.ransac_min_inlier_ratio, cfg.seed
        )
        timings["pnp"] += time.perf_counter() - t0
        if pose is None or ransac_inliers < cfg.min_inliers:
            return _Attempt(
                REASON_PNP_FAILED,
                f"PnP-RANSAC found {ransac_inliers} inliers among {count} correspondences (need {cfg.min_inliers})",
                num_correspondences=count,
                num_inliers=ransac_inliers,
            )
        num_inliers = int(mask.sum())
        if num_inliers < cfg.min_inliers:
            return _Attempt(
                REASON_PNP_FAILED,
                f"{num_inliers} of {count} correspondences reproject within {cfg.ransac_max_error} px after refinement",
                num_correspondences=count,
                num_inliers=num_inliers,
            )
        return _Attempt(
            reason=None,
            detail=f"{num_inliers} inliers among {count} correspondences",
            num_correspondences=count,
            pose=pose,
            inlier_keypoints=points2d[mask],
            inlier_points3d=points3d[mask],
            num_inliers=num_inliers,
        )


class _Correspondences:
    """The query's 2D-3D correspondences with each mapping image, matched once (on first use) and kept."""

    def __init__(self, localizer: CoarseLocalizer, query: Features, timings: dict[str, float]) -> None:
        self.localizer, self.query, self.timings = localizer, query, timings
        self._pairs: dict[int, np.ndarray] = {}
        self.num_matches: dict[int, int] = {}

    def of(self, image: int) -> np.ndarray:
        """``[M, 2]`` int64 (query keypoint, 3D point id) pairs with mapping image ``image``."""
        if image not in self._pairs:
            self.prefetch([image])
        return self._pairs[image]

    def prefetch(self, images: Iterable[int]) -> None:
        """Match the query with each of ``images`` not matched yet, on the core's threads at once: one image
        per thread, each on one BLAS thread (numpy's products release the GIL), so the result is each image's
        own, whatever the thread count."""
        todo = [i for i in dict.fromkeys(images) if i not in self._pairs]
        if not todo:
            return
        t0 = time.perf_counter()
        workers = _core.num_threads()
        with single_threaded_blas():
            if workers == 1 or len(todo) == 1:
                found = [self._match(i) for i in todo]
            else:
                found = list(self.localizer.matching_pool(workers).map(self._match, todo))
        for image, (pairs, num_matches) in zip(todo, found, strict=True):
            self._pairs[image], self.num_matches[image] = pairs, num_matches
        self.timings["matching"] += time.perf_counter() - t0

    def _match(self, image: int) -> tuple[np.ndarray, int]:
        """The (query keypoint, 3D point id) pairs with mapping image ``image`` and the number of matches."""
        loc = self.localizer
        descriptors = loc.features[loc.model.image_names[image]].descriptors
        point_of_keypoint = loc._point_of_keypoint[image]
        if loc.config.match_triangulated_only:
            candidates = np.flatnonzero(point_of_keypoint >= 0)
            matches = match_mutual_nn(self.query.descriptors, descriptors[candidates], ratio=loc.config.ratio)
            matches[:, 1] = candidates[matches[:, 1]]
        else:
            matches = match_mutual_nn(self.query.descriptors, descriptors, ratio=loc.config.ratio)
        point_ids = point_of_keypoint[matches[:, 1]]
        has_point = point_ids >= 0
        return np.stack([matches[has_point, 0], point_ids[has_point]], axis=1), len(matches)


def pnp_ransac(
    points2d: np.ndarray,
    points3d: np.ndarray,
    camera: pycolmap.Camera,
    max_error: float,
    min_inlier_ratio: float,
    seed: int,
) -> tuple[np.ndarray | None, int, np.ndarray]:
    """PnP-RANSAC then refinement on the inliers (pycolmap, focal length fixed, seeded): ``(cam_from_world or
    None, RANSAC's inlier count, [M] bool: reprojects within ``max_error`` px at the refined pose)``."""
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.estimate_focal_length = False
    estimation.ransac.max_error = max_error
    estimation.ransac.min_inlier_ratio = min_inlier_ratio
    estimation.ransac.random_seed = seed
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.refine_focal_length = False
    refinement.refine_extra_params = False
    answer = pycolmap.estimate_and_refine_absolute_pose(points2d, points3d, camera, estimation, refinement)
    if answer is None:
        return None, 0, np.zeros(len(points2d), bool)
    pose = matrix_from_rigid3d(answer["cam_from_world"])
    return pose, int(answer["num_inliers"]), _reprojects_within(pose, camera, points2d, points3d, max_error)


def _reprojects_within(
    cam_from_world: np.ndarray,
    camera: pycolmap.Camera,
    points2d: np.ndarray,
    points3d: np.ndarray,
    max_error: float,
) -> np.ndarray:
    """``[M]`` bool: the 3D point lies in front of the camera and projects within ``max_error`` px of its 2D point."""
    cam = points3d @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    in_front = cam[:, 2] > 1e-9
    fx, fy, cx, cy = camera.params
    z = np.where(in_front, cam[:, 2], 1.0)
    projected = np.stack([fx * cam[:, 0] / z + cx, fy * cam[:, 1] / z + cy], axis=1)
    return in_front & (np.linalg.norm(projected - points2d, axis=1) <= max_error)
