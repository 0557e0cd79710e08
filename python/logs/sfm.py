"""Sparse structure from known poses: SIFT, pair selection, verified matches, triangulation (COLMAP).

Contract of `triangulate(frames, out_dir, config)`:
- Inputs: posed `Frame`s (``cam_from_world`` held fixed, never refined; intrinsics are pinhole, pixel centres
  at +0.5) and a map directory ``out_dir`` (created when missing).
- Features: SIFT of every frame (`logs.features`) unless ``features`` are passed; either way the features of
  the frames, in frame order, are written to ``out_dir/features.npz``.
- Pairs: all pairs for at most ``config.exhaustive_max_images`` frames, otherwise each frame with its
  ``config.num_neighbors`` nearest frames by camera centre among those whose optical axes differ by at most
  ``config.max_pair_angle_deg``.
- Matches: mutual nearest neighbours with the ratio test (`match_mutual_nn`), then geometric verification:
  ``"poses"`` (default) keeps the matches whose Sampson distance to the epipolar geometry of the known
  relative pose is at most ``config.max_epipolar_error`` px; ``"ransac"`` uses COLMAP's two-view geometry
  estimation (E/F/H). Pairs with fewer than ``config.min_num_inliers`` verified matches are dropped.
- Triangulation: COLMAP's point triangulator (`pycolmap.triangulate_points`) with the poses fixed. Two-view
  tracks are kept by default (COLMAP drops them, which halves recall on few-shot maps).
- Optional sensor depth (``config.depth_points``): every keypoint that got no triangulated point but has a
  valid depth is back-projected into a point observed by that keypoint alone (track length 1).
- Outputs: the COLMAP binary model in ``out_dir/sparse`` (image ids are frame index + 1; image names are the
  frame names; written to a temp directory, then renamed) and a `SparseModel` with points ``[P, 3]``
  float64, colours ``[P, 3]`` uint8 (mean colour at the observations) and the tracks as flat arrays.
  Points are numbered ``0..P-1`` in increasing COLMAP point3D id.
`load_sparse_model(map_dir)` reads the same `SparseModel` back from ``map_dir/sparse``.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import pycolmap
from tqdm import tqdm

from .datasets.base import Frame, Intrinsics
from .datasets.images import decode_image, load_frame_depth
from .errors import InputError
from .executor import Executor
from .features import (
    Features,
    SiftConfig,
    colmap_log_level,
    extract_sift,
    load_features,
    match_mutual_nn,
    read_grey,
    save_features,
)
from .fileio import OutputDir, in_directory_output
from .mapdir import FEATURES, SPARSE


@dataclass(frozen=True)
class SfmConfig:
    """Settings of `triangulate` (defaults: the measured baseline of METHOD.md §5)."""

    sift: SiftConfig = field(default_factory=SiftConfig)
    exhaustive_max_images: int = 60  # all pairs up to this many frames, pose-proximity pairs beyond
    num_neighbors: int = 20  # pose-proximity pairs per frame
    max_pair_angle_deg: float = 60.0  # largest angle between optical axes of a proximity pair
    ratio: float = 0.8  # ratio test on descriptor angles
    verification: str = "poses"  # "poses" (epipolar check with the known poses) or "ransac" (COLMAP E/F/H)
    max_epipolar_error: float = 4.0  # px, Sampson distance ("poses") or RANSAC threshold ("ransac")
    min_num_inliers: int = 15  # verified matches a pair needs to be used
    keep_two_view_tracks: bool = True
    min_tri_angle_deg: float = 1.5  # COLMAP's filter on the triangulation angle
    max_reproj_error: float = 4.0  # px, COLMAP's filter on the reprojection error
    depth_points: bool = False  # back-project untriangulated keypoints with valid sensor depth
    depth_min: float = 0.1  # metres; depth outside [depth_min, depth_max] is invalid
    depth_max: float = 10.0
    progress: bool = True  # tqdm bars
    verbose: bool = False  # let COLMAP log (INFO) instead of errors only


@dataclass
class SparseModel:
    """Triangulated points of a map and which keypoints observe them.

    The tracks are flat and sorted by point: observation ``t`` says keypoint ``track_keypoint[t]`` of image
    ``track_image[t]`` (an index into ``image_names``) observes point ``track_point[t]``.
    """

    image_names: list[str]
    points: np.ndarray  # [P, 3] float64, world frame
    colors: np.ndarray  # [P, 3] uint8 RGB
    errors: np.ndarray  # [P] float64, mean reprojection error in px (0 for depth points)
    track_point: np.ndarray  # [T] int64
    track_image: np.ndarray  # [T] int64
    track_keypoint: np.ndarray  # [T] int64
    stats: dict = field(default_factory=dict)  # counts and timings of the run that built it

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    def track_lengths(self) -> np.ndarray:
        """``[P]`` number of observations of each point."""
        return np.bincount(self.track_point, minlength=self.num_points)

    def point_of_keypoint(self, num_keypoints: Sequence[int]) -> list[np.ndarray]:
        """Per image, ``[num_keypoints[i]]`` int64: the point each keypoint observes, -1 for none."""
        out = [np.full(n, -1, dtype=np.int64) for n in num_keypoints]
        for image, rows in enumerate(self._rows_by_image()):
            out[image][self.track_keypoint[rows]] = self.track_point[rows]
        return out

    def points_of_images(self) -> list[np.ndarray]:
        """Per image, the sorted unique indices of the points it observes."""
        return [np.unique(self.track_point[rows]) for rows in self._rows_by_image()]

    def _rows_by_image(self) -> list[np.ndarray]:
        order = np.argsort(self.track_image, kind="stable")
        counts = np.bincount(self.track_image, minlength=len(self.image_names))
        return np.split(order, np.cumsum(counts)[:-1])


# --------------------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------------------


def triangulate(
    frames: Sequence[Frame],
    out_dir: str | os.PathLike[str],
    config: SfmConfig | None = None,
    features: Mapping[str, Features] | None = None,
    executor: Executor | None = None,
) -> SparseModel:
    """Triangulate the mapping frames with their poses fixed; see the module docstring. ``executor`` runs the
    SIFT extraction (`extract_features`)."""
    config = config or SfmConfig()
    _check_config(config)
    frames = list(frames)
    if len(frames) < 2:
        raise InputError(f"triangulate needs at least 2 frames, got {len(frames)}")
    names = [f.name for f in frames]
    if len(set(names)) != len(names):
        raise InputError("frame names must be unique")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stats: dict = {"num_images": len(frames)}

    t0 = time.perf_counter()
    if features is None:
        features = extract_features(frames, config.sift, config.progress, executor)
    missing = [n for n in names if n not in features]
    if missing:
        raise InputError(f"features missing for {len(missing)} frames, e.g. {missing[0]!r}")
    feats = [features[n] for n in names]
    save_features(out_dir / FEATURES, dict(zip(names, feats, strict=True)))
    stats["time_features_s"] = time.perf_counter() - t0
    stats["num_keypoints"] = int(sum(len(f) for f in feats))

    t0 = time.perf_counter()
    pairs = select_pairs(frames, config)
    verified: dict[tuple[int, int], np.ndarray] = {}
    for i, j in tqdm(pairs, desc="match", disable=not config.progress, leave=False):
        matches = match_mutual_nn(feats[i].descriptors, feats[j].descriptors, ratio=config.ratio)
        inliers = verify_matches(frames[i], frames[j], feats[i], feats[j], matches, config)
        if len(inliers) >= config.min_num_inliers:
            verified[(i, j)] = inliers
    stats["time_matching_s"] = time.perf_counter() - t0
    stats["num_pairs"] = len(pairs)
    stats["num_verified_pairs"] = len(verified)
    stats["num_verified_matches"] = int(sum(len(m) for m in verified.values()))

    t0 = time.perf_counter()
    reconstruction = _triangulate_colmap(frames, feats, verified, config)
    if config.depth_points:
        stats["num_depth_points"] = _add_depth_points(reconstruction, frames, feats, config)
    stats["time_triangulation_s"] = time.perf_counter() - t0

    model = _model_from_reconstruction(reconstruction, names)
    model.colors = _mean_colors(frames, feats, model, config.progress)
    for point_id, rgb in zip(sorted(reconstruction.points3D), model.colors, strict=True):
        reconstruction.points3D[point_id].color = rgb
    _write_model_atomic(reconstruction, out_dir / SPARSE)
    lengths = model.track_lengths()
    stats["num_points"] = model.num_points
    stats["num_two_view_points"] = int(np.sum(lengths == 2))
    stats["mean_track_length"] = float(lengths.mean()) if len(lengths) else 0.0
    model.stats = stats
    return model


def load_sparse_model(map_dir: str | os.PathLike[str]) -> SparseModel:
    """The `SparseModel` stored in ``map_dir/sparse`` (images in image-id order)."""
    path = Path(map_dir) / SPARSE
    if not (path / "points3D.bin").exists():
        raise FileNotFoundError(f"no COLMAP model in {path}")
    reconstruction = pycolmap.Reconstruction()
    reconstruction.read_binary(str(path))
    image_ids = sorted(reconstruction.images)
    names = [reconstruction.images[i].name for i in image_ids]
    model = _model_from_reconstruction(reconstruction, names)
    ids = sorted(reconstruction.points3D)
    model.colors = np.array([reconstruction.points3D[i].color for i in ids], dtype=np.uint8).reshape(-1, 3)
    return model


# --------------------------------------------------------------------------------------------------------
# Stages
# --------------------------------------------------------------------------------------------------------


def extract_features(
    frames: Sequence[Frame],
    config: SiftConfig | None = None,
    progress: bool = True,
    executor: Executor | None = None,
) -> dict[str, Features]:
    """SIFT features of each frame's image, keyed by frame name, in frame order; with an ``executor``
    (`logs.executor`, e.g. Ray tasks) the frames are handed to it, else they run in a plain loop here."""
    if executor is not None:
        frames = list(frames)
        found = executor(partial(frame_features, config=config), frames, desc="sift")
        return {frame.name: features for frame, features in zip(frames, found, strict=True)}
    out: dict[str, Features] = {}
    for frame in tqdm(frames, desc="sift", disable=not progress, leave=False):
        out[frame.name] = frame_features(frame, config)
    return out


def frame_features(frame: Frame, config: SiftConfig | None = None) -> Features:
    """SIFT features of one frame's image (its size checked against its intrinsics)."""
    image = read_grey(frame.image_path)
    h, w = image.shape
    if (w, h) != (frame.intrinsics.width, frame.intrinsics.height):
        raise InputError(
            f"{frame.name}: image is {w}x{h} but intrinsics say "
            f"{frame.intrinsics.width}x{frame.intrinsics.height}"
        )
    return extract_sift(image, config)


def select_pairs(frames: Sequence[Frame], config: SfmConfig | None = None) -> list[tuple[int, int]]:
    """Image pairs ``(i, j)``, ``i < j``, sorted: exhaustive for small sets, pose proximity otherwise."""
    config = config or SfmConfig()
    n = len(frames)
    if n <= config.exhaustive_max_images:
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    poses = np.stack([f.cam_from_world for f in frames])
    centers = -np.einsum("nji,nj->ni", poses[:, :3, :3], poses[:, :3, 3])  # -R^T t
    axes = poses[:, 2, :3]  # optical axis (camera z) in world: third row of R
    dist = np.linalg.norm(centers[:, None] - centers[None], axis=-1)
    cos_angle = np.clip(axes @ axes.T, -1.0, 1.0)
    dist[cos_angle < np.cos(np.deg2rad(config.max_pair_angle_deg))] = np.inf
    np.fill_diagonal(dist, np.inf)
    pairs: set[tuple[int, int]] = set()
    k = min(config.num_neighbors, n - 1)
    for i in range(n):
        for j in np.argsort(dist[i], kind="stable")[:k]:
            if np.isfinite(dist[i, j]):
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def verify_matches(
    frame1: Frame,
    frame2: Frame,
    features1: Features,
    features2: Features,
    matches: np.ndarray,
    config: SfmConfig | None = None,
) -> np.ndarray:
    """The geometrically consistent subset ``[M', 2]`` of ``matches`` (see the module docstring)."""
    config = config or SfmConfig()
    if len(matches) == 0:
        return matches.reshape(0, 2)
    x1 = features1.keypoints[matches[:, 0]].astype(np.float64)
    x2 = features2.keypoints[matches[:, 1]].astype(np.float64)
    if config.verification == "poses":
        f_matrix = fundamental_from_poses(frame1, frame2)
        error = sampson_distance(f_matrix, x1, x2)
        return matches[error <= config.max_epipolar_error]
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.max_error = config.max_epipolar_error
    options.ransac.random_seed = 0
    options.min_num_inliers = config.min_num_inliers
    geometry = pycolmap.estimate_calibrated_two_view_geometry(
        colmap_camera(frame1.intrinsics),
        x1,
        colmap_camera(frame2.intrinsics),
        x2,
        np.stack([np.arange(len(matches))] * 2, axis=1).astype(np.uint32),
        options,
    )
    inlier_rows = np.asarray(geometry.inlier_matches, dtype=np.int64).reshape(-1, 2)[:, 0]
    kinds = pycolmap.TwoViewGeometryConfiguration
    if geometry.config in (kinds.UNDEFINED, kinds.DEGENERATE, kinds.WATERMARK):
        return matches[:0]
    return matches[np.sort(inlier_rows)]


def fundamental_from_poses(frame1: Frame, frame2: Frame) -> np.ndarray:
    """The fundamental matrix ``F`` with ``x2^T F x1 = 0`` (homogeneous pixels) from the two known poses."""
    cam2_from_cam1 = frame2.cam_from_world @ np.linalg.inv(frame1.cam_from_world)
    r, t = cam2_from_cam1[:3, :3], cam2_from_cam1[:3, 3]
    t_cross = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    k1_inv = np.linalg.inv(frame1.intrinsics.matrix())
    k2_inv = np.linalg.inv(frame2.intrinsics.matrix())
    return k2_inv.T @ t_cross @ r @ k1_inv


def sampson_distance(f_matrix: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """``[M]`` Sampson distance in pixels of correspondences ``x1, x2`` ``[M, 2]`` to ``F``."""
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2, np.ones(len(x2))]
    fx1 = h1 @ f_matrix.T  # rows: F x1
    ftx2 = h2 @ f_matrix  # rows: F^T x2
    num = np.sum(h2 * fx1, axis=1) ** 2
    den = fx1[:, 0] ** 2 + fx1[:, 1] ** 2 + ftx2[:, 0] ** 2 + ftx2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-30))


# --------------------------------------------------------------------------------------------------------
# COLMAP plumbing
# --------------------------------------------------------------------------------------------------------


def colmap_camera(intrinsics: Intrinsics, camera_id: int | None = None) -> pycolmap.Camera:
    """A PINHOLE `pycolmap.Camera` of the intrinsics."""
    kwargs = {} if camera_id is None else {"camera_id": camera_id}
    return pycolmap.Camera(
        model="PINHOLE",
        width=int(intrinsics.width),
        height=int(intrinsics.height),
        params=[intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy],
        **kwargs,
    )


def rigid3d(cam_from_world: np.ndarray) -> pycolmap.Rigid3d:
    """A `pycolmap.Rigid3d` from a 4x4 ``cam_from_world`` (built from the matrix: no quaternion order)."""
    pose = np.asarray(cam_from_world, dtype=np.float64)
    return pycolmap.Rigid3d(pycolmap.Rotation3d(pose[:3, :3]), pose[:3, 3])


def matrix_from_rigid3d(rigid: pycolmap.Rigid3d) -> np.ndarray:
    """The 4x4 matrix of a `pycolmap.Rigid3d`."""
    out = np.eye(4)
    out[:3, :4] = np.asarray(rigid.matrix())
    return out


def _triangulate_colmap(
    frames: Sequence[Frame],
    feats: Sequence[Features],
    verified: Mapping[tuple[int, int], np.ndarray],
    config: SfmConfig,
) -> pycolmap.Reconstruction:
    camera_ids: dict[Intrinsics, int] = {}
    for frame in frames:
        camera_ids.setdefault(frame.intrinsics, len(camera_ids) + 1)
    reconstruction = pycolmap.Reconstruction()
    with tempfile.TemporaryDirectory(prefix="logs-sfm-") as tmp:
        db_path = Path(tmp) / "database.db"
        database = pycolmap.Database.open(str(db_path))
        try:
            for intrinsics, camera_id in camera_ids.items():
                camera = colmap_camera(intrinsics, camera_id)
                database.write_camera(camera, use_camera_id=True)
                reconstruction.add_camera_with_trivial_rig(camera)
            for index, (frame, feat) in enumerate(zip(frames, feats, strict=True)):
                image = pycolmap.Image(
                    name=frame.name,
                    keypoints=feat.keypoints.astype(np.float64).reshape(-1, 2),
                    camera_id=camera_ids[frame.intrinsics],
                    image_id=index + 1,
                )
                database.write_image(image, use_image_id=True)
                database.write_keypoints(index + 1, feat.keypoints.astype(np.float32).reshape(-1, 2))
                reconstruction.add_image_with_trivial_frame(image, rigid3d(frame.cam_from_world))
            for (i, j), inliers in verified.items():
                geometry = pycolmap.TwoViewGeometry(
                    config=pycolmap.TwoViewGeometryConfiguration.CALIBRATED,
                    inlier_matches=inliers.astype(np.uint32),
                )
                database.write_two_view_geometry(i + 1, j + 1, geometry)
        finally:
            database.close()

        options = pycolmap.IncrementalPipelineOptions()
        options.min_num_matches = config.min_num_inliers
        options.extract_colors = False
        options.num_threads = 1  # deterministic; triangulation with fixed poses is fast anyway
        options.random_seed = 0
        options.triangulation.ignore_two_view_tracks = not config.keep_two_view_tracks
        options.triangulation.min_angle = config.min_tri_angle_deg
        options.triangulation.random_seed = 0
        options.mapper.filter_min_tri_angle = config.min_tri_angle_deg
        options.mapper.filter_max_reproj_error = config.max_reproj_error
        out_tmp = Path(tmp) / "sparse"
        out_tmp.mkdir()
        with colmap_log_level(config.verbose):
            reconstruction = pycolmap.triangulate_points(
                reconstruction, str(db_path), tmp, str(out_tmp), clear_points=True, options=options
            )
    return reconstruction


def _add_depth_points(
    reconstruction: pycolmap.Reconstruction,
    frames: Sequence[Frame],
    feats: Sequence[Features],
    config: SfmConfig,
    depths: Sequence[np.ndarray | None] | None = None,
) -> int:
    """Add one single-observation point per untriangulated keypoint with valid depth; returns the count.
    ``depths``: per frame a depth map on its image grid at any resolution (None: no depth), else each frame's
    sensor depth."""
    added = 0
    for index, (frame, feat) in enumerate(zip(frames, feats, strict=True)):
        if depths is not None:
            depth = depths[index]
        else:
            depth = load_frame_depth(frame) if frame.depth_path is not None else None
        if depth is None or len(feat) == 0:
            continue
        image = reconstruction.images[index + 1]
        taken = np.zeros(len(feat), dtype=bool)
        taken[np.asarray(image.get_observation_point2D_idxs(), dtype=np.int64)] = True
        k = frame.intrinsics
        sx, sy = depth.shape[1] / k.width, depth.shape[0] / k.height  # keypoints are full-resolution pixels
        cols = np.clip((feat.keypoints[:, 0] * sx).astype(np.int64), 0, depth.shape[1] - 1)
        rows = np.clip((feat.keypoints[:, 1] * sy).astype(np.int64), 0, depth.shape[0] - 1)
        z = depth[rows, cols]
        ok = ~taken & (z >= config.depth_min) & (z <= config.depth_max)
        x_cam = np.stack(
            [
                (feat.keypoints[ok, 0] - k.cx) / k.fx * z[ok],
                (feat.keypoints[ok, 1] - k.cy) / k.fy * z[ok],
                z[ok],
            ],
            axis=1,
        )
        world_from_cam = np.linalg.inv(frame.cam_from_world)
        x_world = x_cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        for keypoint, xyz in zip(np.flatnonzero(ok), x_world, strict=True):
            track = pycolmap.Track([pycolmap.TrackElement(index + 1, int(keypoint))])
            reconstruction.add_point3D(xyz, track)
            added += 1
    return added


def add_depth_points(
    map_dir: str | os.PathLike[str],
    frames: Sequence[Frame],
    depths: Sequence[np.ndarray | None],
    config: SfmConfig | None = None,
) -> int:
    """Give every mapping keypoint of the model in ``map_dir/sparse`` that has no 3D point one from
    ``depths`` (per frame, see `_add_depth_points`), rewrite the model, return how many were added. Used with
    the depth the finished map renders, so PnP has 2D-3D correspondences where triangulation found none."""
    config = config or SfmConfig()
    map_dir = Path(map_dir)
    reconstruction = pycolmap.Reconstruction()
    reconstruction.read_binary(str(map_dir / SPARSE))
    names = [reconstruction.images[i].name for i in sorted(reconstruction.images)]
    if names != [f.name for f in frames]:
        raise InputError(f"{map_dir / SPARSE}: the model's images are not the frames given")
    features = load_features(map_dir / FEATURES)
    added = _add_depth_points(reconstruction, frames, [features[n] for n in names], config, depths)
    _write_model_atomic(reconstruction, map_dir / SPARSE)
    return added


def _model_from_reconstruction(reconstruction: pycolmap.Reconstruction, names: Sequence[str]) -> SparseModel:
    position = {name: i for i, name in enumerate(names)}
    index_of_id = {image_id: position[image.name] for image_id, image in reconstruction.images.items()}
    point_ids = sorted(reconstruction.points3D)
    points = np.zeros((len(point_ids), 3))
    errors = np.zeros(len(point_ids))
    tp: list[int] = []
    ti: list[int] = []
    tk: list[int] = []
    for p, point_id in enumerate(point_ids):
        point = reconstruction.points3D[point_id]
        points[p] = point.xyz
        errors[p] = max(float(point.error), 0.0)
        for element in point.track.elements:
            tp.append(p)
            ti.append(index_of_id[element.image_id])
            tk.append(element.point2D_idx)
    return SparseModel(
        image_names=list(names),
        points=points,
        colors=np.zeros((len(point_ids), 3), np.uint8),
        errors=errors,
        track_point=np.array(tp, dtype=np.int64),
        track_image=np.array(ti, dtype=np.int64),
        track_keypoint=np.array(tk, dtype=np.int64),
    )


def _mean_colors(
    frames: Sequence[Frame], feats: Sequence[Features], model: SparseModel, progress: bool
) -> np.ndarray:
    sums = np.zeros((model.num_points, 3))
    for index, frame in enumerate(tqdm(frames, desc="colours", disable=not progress, leave=False)):
        sel = model.track_image == index
        if not np.any(sel):
            continue
        bgr = decode_image(frame.image_path, "color")
        xy = feats[index].keypoints[model.track_keypoint[sel]]
        cols = np.clip(xy[:, 0].astype(np.int64), 0, bgr.shape[1] - 1)
        rows = np.clip(xy[:, 1].astype(np.int64), 0, bgr.shape[0] - 1)
        np.add.at(sums, model.track_point[sel], bgr[rows, cols, ::-1].astype(np.float64))
    counts = np.maximum(model.track_lengths(), 1)[:, None]
    return np.clip(np.round(sums / counts), 0, 255).astype(np.uint8)


def _write_model_atomic(reconstruction: pycolmap.Reconstruction, path: Path) -> None:
    """The model as a directory output (``sparse.partial`` renamed into place); an existing ``sparse/`` is
    replaced only when logs wrote it (its marker, or it lies in a map logs is building)."""
    output = OutputDir(path, "sparse-model", "model", recognise=in_directory_output)
    work = output.open()
    try:
        reconstruction.write_binary(str(work))
    except BaseException:
        output.discard()
        raise
    output.commit()


def _check_config(config: SfmConfig) -> None:
    if config.verification not in ("poses", "ransac"):
        raise InputError(f"verification must be 'poses' or 'ransac', got {config.verification!r}")
    if config.min_num_inliers < 1 or config.num_neighbors < 1:
        raise InputError("min_num_inliers and num_neighbors must be positive")
    if not 0.0 < config.ratio <= 1.0:
        raise InputError(f"ratio must be in (0, 1], got {config.ratio}")
