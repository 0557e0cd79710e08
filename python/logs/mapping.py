"""`logs map`: posed images of a dataset → a Gaussian-splatting map directory ready for localization.

Stages (each one a function, the CLI runs them in order):
1. dataset + split (`logs.datasets`): mapping frames with `cam_from_world`, the rest are queries;
2. sparse SfM with the known poses (`logs.sfm`, SIFT + triangulation) and the retrieval index;
3. Gaussians initialised from the SfM points: colour of the point, isotropic scale from the mean squared
   distance to the 3 nearest neighbours (3DGS), identity rotation, opacity 0.1;
4. training in the Rust core (`logs._core.Trainer`) on the mapping images at `--downscale`, with sensor depth
   (`--depth sensor`), a folder of depth priors (`--depth DIR`, one `<name>.npy` or 16-bit `<name>.png` in
   millimetres per image) and pseudo views whose prior is the nearest mapping view's depth forward-warped
   into them (few-shot, METHOD.md §1.4);
5. quality (PSNR on the mapping views, and on the query views at their ground-truth poses);
6. map-optimal poses of the mapping views (`logs.alignment`: where the finished map renders each one best,
   which localization uses to express its poses in the frame of the given ones) and `map.json`.

The map is built in `MAP_DIR.partial/` and renamed to `MAP_DIR` when complete, so an interrupted run never
leaves a map that looks finished; `--resume` continues from the last training checkpoint in the partial
directory (Gaussians + iteration; Adam moments restart from zero).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from logs import _core, distributed
from logs.alignment import map_optimal_poses
from logs.datasets import load_dataset, select_split
from logs.datasets.base import Frame, Intrinsics
from logs.datasets.images import load_color, load_depth, load_frame
from logs.depth_icp import DepthGrid
from logs.depth_prior import MvsConfig, mvs_priors, sparse_priors, split_prior
from logs.errors import InputError, Terminated
from logs.evaluate import pose_errors
from logs.executor import Executor
from logs.features import load_features
from logs.fileio import directory_kind, is_inside, read_json, read_text, write_json
from logs.geometry import SH_C0, camera_of, warp_depth
from logs.mapdir import FEATURES, GAUSSIANS, KIND, Map, MapInfo, MappingView
from logs.options import float_at_least, non_negative_float, non_negative_int, positive_float, positive_int
from logs.retrieval import build_retrieval_index
from logs.sfm import SfmConfig, SparseModel, add_depth_points, triangulate

CHECKPOINT = "checkpoint"
CHECKPOINT_STATE = "state.json"
# A pseudo view's warped depth must cover this fraction of it (multi-view stereo on few views covers little).
MIN_PSEUDO_COVERAGE = 0.05
# Depth for training: the sensor's, none, multi-view stereo on the mapping views, the SfM points' depth, or
# (anything else) a folder of priors.
DEPTH_SOURCES = ("sensor", "none", "mvs", "sparse")


@dataclass
class MapConfig:
    """Mapping settings; the defaults suit a few-shot indoor map on a 2-core CPU."""

    iterations: int = 3000
    downscale: float = 2.0
    depth: str = "sensor"  # "sensor", "none", "mvs", "sparse" or a directory of depth priors
    mvs_confidence: float = 0.5  # MVS depth at least this confident is metric (L1); all of it is a prior
    # Weight of the sensor-depth L1 (metres). METHOD's 0.05 leaves the few-shot geometry where SfM put it
    # (redkitchen, 10 views: 63 mm median depth error at the queries); 0.5 brings it to 18 mm, +0.5 dB
    # PSNR at the queries and 2.7 -> 2.3 cm median after Gauss-Newton refinement (scripts/bench_localize.py).
    lambda_depth: float = 0.5
    # Degree of the colours' spherical harmonics; None: 1 with sensor depth, 3 (3DGS) otherwise. With sensor
    # depth and 10 views degree 3 fits each view's exposure and noise as view dependence, which the map then
    # shows between its views (redkitchen, 10 frames, validation queries, two seeds: Gauss-Newton 2.18 / 2.09
    # -> 1.93 / 2.01 cm, 2.10 / 2.05 -> 1.88 / 1.80 cm started at the true pose; 50 frames: the same accuracy,
    # mapping 15 % faster). Without depth the two seeds disagree (from the true pose +0.16 / -0.23 cm, the
    # rotation worse in both), so those maps keep degree 3 (docs/benchmarks.md).
    sh_degree: int | None = None
    pseudo_views_per_pair: int = 4  # K interpolated views between consecutive mapping views (0 = off)
    checkpoint_every: int = 500
    depth_points: bool = False  # with sensor depth: every untriangulated keypoint gets a 3D point from it
    # Dense initialisation: also back-project every N-th pixel of the views' metric depth (0 = SfM points only)
    init_stride: int = 0
    # After training, every mapping keypoint without a 3D point gets one at the depth the map renders there
    # (where it is opaque): PnP then has 2D-3D correspondences where triangulation of few views found none.
    # redkitchen, 10 views: 786 SfM points -> 18k; PnP on the validation queries 3.39 cm / 1.58° -> 2.40 / 0.95.
    map_depth_points: bool = True
    max_gaussians: int = 400_000  # density control stops growing the map here (memory and speed on a CPU)
    # Per-view exposure compensation: each view's loss compares e^a·render + b, its (a, b) learnt at this
    # rate (0 = off, as 3DGS), so the map's colours need not absorb each view's auto-exposure.
    exposure_lr: float = 0.0
    seed: int = 0
    train: dict = field(default_factory=dict)  # extra settings of logs._core.TrainConfig (checked by check())

    def check(self) -> None:
        """InputError naming the first setting out of range (the CLI's option types check the same)."""
        rules = [
            ("iterations", self.iterations >= 1, ">= 1"),
            ("downscale", np.isfinite(self.downscale) and self.downscale >= 1, ">= 1"),
            (
                "lambda_depth",
                np.isfinite(self.lambda_depth) and self.lambda_depth >= 0,
                "a finite number >= 0",
            ),
            ("sh_degree", self.sh_degree is None or 0 <= self.sh_degree <= 3, "0 to 3 or None"),
            ("pseudo_views_per_pair", self.pseudo_views_per_pair >= 0, ">= 0"),
            ("checkpoint_every", self.checkpoint_every >= 1, ">= 1"),
            ("max_gaussians", self.max_gaussians >= 1, ">= 1"),
            ("init_stride", self.init_stride >= 0, ">= 0"),
            ("mvs_confidence", 0.0 <= self.mvs_confidence <= 1.0, "in [0, 1]"),
            ("exposure_lr", np.isfinite(self.exposure_lr) and self.exposure_lr >= 0, "a finite number >= 0"),
        ]
        for name, ok, rule in rules:
            if not ok:
                raise InputError(f"MapConfig.{name} must be {rule}, got {getattr(self, name)!r}")
        try:
            _core.TrainConfig(**self.trainer_options())
        except TypeError as e:  # a misspelt key of `train`
            raise InputError(f"MapConfig.train: {e}") from None

    def resolved_sh_degree(self, views: list[LoadedView]) -> int:
        """`sh_degree`, or when None the default for the mapping views: 1 when they have sensor depth (``depth =
        "sensor"`` and a depth image for some view), else 3 — a ``"sensor"`` dataset without depth images is
        RGB data."""
        if self.sh_degree is not None:
            return self.sh_degree
        has_sensor_depth = self.depth == "sensor" and any(v.depth is not None for v in views)
        return 1 if has_sensor_depth else 3

    def trainer_options(self) -> dict:
        it = self.iterations
        # The 3DGS schedule is for 30k iterations: shorter runs keep its proportions but densify every 100
        # iterations as it does (more often multiplies the Gaussians far beyond what the views support).
        options = {
            "iterations": it,
            "densify_from": min(500, it // 6),
            "densify_until": it // 2,
            "densify_every": 100,
            "opacity_reset_every": 3000 if it > 6000 else it + 1,
            "sh_increase_every": max(1, min(1000, it // 6)),
            "max_gaussians": self.max_gaussians,
            "lambda_depth": self.lambda_depth,
            "exposure_lr": self.exposure_lr,
            "seed": self.seed,
        }
        options.update(self.train)
        return options


PRESETS: dict[str, MapConfig] = {
    "fast": MapConfig(iterations=1000, downscale=4.0),
    "default": MapConfig(),
    "full": MapConfig(iterations=30000, downscale=1.0, checkpoint_every=2000),
}

# What `--preset` defaults to for each dataset format: resolution and depth suited to its images. Formats
# without depth get the multi-view-stereo prior (logs.depth_prior), the geometric stand-in for the paper's
# monocular depth network, so the few-shot machinery (depth loss, pseudo views) runs on RGB data too.
FORMAT_PRESETS: dict[str, MapConfig] = {
    "7scenes": MapConfig(downscale=2.0, depth="sensor"),  # 640x480 RGB-D
    "cambridge": MapConfig(downscale=4.0, depth="mvs"),  # 1920x1080 RGB
    "llff": MapConfig(downscale=1.0, depth="mvs"),  # images_8 are already ~500x380
    "mipnerf360": MapConfig(downscale=1.0, depth="mvs"),  # images_4 / images_8
    "colmap": MapConfig(downscale=2.0, depth="mvs"),
    "nerfstudio": MapConfig(downscale=2.0, depth="sensor"),  # depth is used where the frames have it
    "images": MapConfig(downscale=2.0, depth="mvs"),
}


def initial_gaussians(
    model: SparseModel, sh_degree: int, extra: tuple[np.ndarray, np.ndarray] | None = None
) -> _core.Gaussians:
    """One Gaussian per SfM point (3DGS initialisation), plus the ``extra`` (points [M, 3], colours [M, 3]
    uint8) of a dense initialisation."""
    points = model.points.astype(np.float64)
    colors = model.colors.astype(np.float32)
    if extra is not None:
        points = np.concatenate([points, extra[0].astype(np.float64)])
        colors = np.concatenate([colors, extra[1].astype(np.float32)])
    if len(points) < 4:
        raise InputError(f"SfM produced {len(points)} points; at least 4 are needed to initialise a map")
    dist, _ = cKDTree(points).query(points, k=4)
    mean_sq = np.mean(dist[:, 1:] ** 2, axis=1)
    log_scale = 0.5 * np.log(np.maximum(mean_sq, 1e-14))
    n, k = len(points), (sh_degree + 1) ** 2
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, 0, :] = (colors / 255.0 - 0.5) / SH_C0
    quats = np.zeros((n, 4), np.float32)
    quats[:, 0] = 1.0
    raw_opacity = np.full(n, np.log(0.1 / 0.9), np.float32)
    return _core.Gaussians(points, np.repeat(log_scale[:, None], 3, axis=1), quats, raw_opacity, sh)


@dataclass
class LoadedView:
    frame: Frame
    intrinsics: Intrinsics
    color: np.ndarray  # [H, W, 3] float32
    depth: np.ndarray | None  # [H, W] metres, 0 = invalid
    prior: np.ndarray | None  # [H, W] depth prior (any scale), 0 = invalid


def load_views(frames: list[Frame], config: MapConfig) -> list[LoadedView]:
    views = []
    prior_dir = None if config.depth in DEPTH_SOURCES else Path(config.depth)
    if prior_dir is not None and not prior_dir.is_dir():
        raise FileNotFoundError(f"{prior_dir}: depth-prior directory not found")
    for frame in tqdm(frames, desc="load images", unit="img", leave=False):
        if config.depth == "sensor":
            color, depth, intrinsics = load_frame(frame, config.downscale)
        else:  # no sensor depth wanted: do not read it
            (color, intrinsics), depth = load_color(frame, config.downscale), None
        prior = _load_prior(prior_dir, frame, config.downscale, intrinsics) if prior_dir else None
        views.append(LoadedView(frame, intrinsics, color, depth, prior))
    return views


def _load_prior(folder: Path, frame: Frame, downscale: float, intrinsics: Intrinsics) -> np.ndarray:
    stem = frame.name.replace("/", "__")
    for candidate in (folder / f"{stem}.npy", folder / f"{stem}.png"):
        if candidate.is_file():
            if candidate.suffix == ".npy":
                prior = load_depth(candidate, 1.0)  # any scale: only its shape over the image matters
                prior = cv2.resize(
                    prior, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_NEAREST
                )
            else:
                prior = load_depth(candidate, 1000.0, downscale)
            if prior.shape != (intrinsics.height, intrinsics.width):
                raise InputError(
                    f"{candidate}: prior is {prior.shape[::-1]}, image is {intrinsics.width}x{intrinsics.height}"
                )
            return np.where(np.isfinite(prior), prior, 0.0).astype(np.float32)
    raise FileNotFoundError(f"{folder}: no depth prior for {frame.name} (expected {stem}.npy or {stem}.png)")


def grid_depth_points(views: list[LoadedView], stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Points [M, 3] and colours [M, 3] uint8 back-projected from every ``stride``-th pixel (both axes) of the
    views' metric depth (sensor, or confident multi-view stereo), one per voxel of half the median grid spacing
    (so overlapping views do not stack points). Empty when no view has depth."""
    points, colors, footprints = [], [], []
    for view in views:
        if view.depth is None:
            continue
        k = view.intrinsics
        v, u = np.mgrid[stride // 2 : k.height : stride, stride // 2 : k.width : stride]
        z = view.depth[v, u].astype(np.float64)
        ok = z > 0
        u, v, z = u[ok], v[ok], z[ok]
        cam = np.stack([(u + 0.5 - k.cx) / k.fx * z, (v + 0.5 - k.cy) / k.fy * z, z], axis=1)
        world_from_cam = np.linalg.inv(view.frame.cam_from_world)
        points.append(cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3])
        colors.append(np.clip(np.round(view.color[v, u] * 255.0), 0, 255).astype(np.uint8))
        footprints.append(z * stride / k.fx)
    if not points:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    xyz, rgb = np.concatenate(points), np.concatenate(colors)
    voxel = 0.5 * float(
        np.median(np.concatenate(footprints))
    )  # under the grid spacing: one view never merges
    _, first = np.unique(np.floor(xyz / voxel).astype(np.int64), axis=0, return_index=True)
    keep = np.sort(first)  # the first view's point of each voxel, in view order: deterministic
    return xyz[keep], rgb[keep]


def rendered_depth(gaussians: _core.Gaussians, view: LoadedView, min_occupancy: float = 0.95) -> np.ndarray:
    """The map's expected depth ``D / O`` at a view's given pose, where it is opaque (``O >= min_occupancy``),
    else 0: where the finished map has geometry."""
    r = _core.render(gaussians, camera_of(view.intrinsics), view.frame.cam_from_world)
    opaque = r.occupancy >= min_occupancy
    return np.where(opaque, r.depth / np.maximum(r.occupancy, 1e-6), 0.0).astype(np.float32)


def add_geometric_priors(
    views: list[LoadedView],
    model: SparseModel,
    config: MapConfig,
    work: Path,
    executor: Executor | None = None,
) -> dict:
    """With ``depth = "mvs"`` or ``"sparse"``, give each view its metric depth (for the L1 loss) and prior (for
    the Pearson loss) from geometry (`logs.depth_prior`; ``executor`` runs the per-view sweeps); returns what
    was done (for map.json)."""
    if config.depth == "mvs":
        priors = mvs_priors(views, model, MvsConfig(confidence=config.mvs_confidence), executor)
        for view, (depth, confidence) in zip(views, priors, strict=True):
            view.depth, view.prior = split_prior(depth, confidence, config.mvs_confidence)
    elif config.depth == "sparse":
        keypoints = [f.keypoints for f in load_features(work / FEATURES).values()]
        for view, depth in zip(views, sparse_priors(views, model, keypoints), strict=True):
            view.depth = depth
    else:
        return {}
    metric = [float(np.mean(v.depth > 0)) for v in views]
    return {"source": config.depth, "metric_fraction_mean": float(np.mean(metric))}


def pseudo_targets(views: list[LoadedView], per_pair: int) -> list[_core.PseudoTarget]:
    """Pseudo views along the shortest path through the mapping cameras, each with the depth of the nearer
    real view (its prior, else its sensor depth) warped into it, kept when it covers `MIN_PSEUDO_COVERAGE` of
    the view; none when no view has depth."""
    if per_pair <= 0 or len(views) < 2 or all(v.depth is None and v.prior is None for v in views):
        return []
    poses = [v.frame.cam_from_world for v in views]
    targets = []
    for rows, src, dst, alpha in _core.make_pseudo_views(poses, per_pair):
        nearest = views[src] if alpha <= 0.5 else views[dst]
        depth = nearest.prior if nearest.prior is not None else nearest.depth  # the Pearson loss: all of it
        if depth is None:
            continue
        pose = np.asarray(rows)
        prior = warp_depth(depth, nearest.intrinsics, nearest.frame.cam_from_world, nearest.intrinsics, pose)
        if np.count_nonzero(prior) > MIN_PSEUDO_COVERAGE * prior.size:
            targets.append(_core.PseudoTarget(camera_of(nearest.intrinsics), pose, prior))
    return targets


def mean_psnr(gaussians: _core.Gaussians, views: list[LoadedView]) -> float:
    values = [
        _core.psnr(_core.render(gaussians, camera_of(v.intrinsics), v.frame.cam_from_world).color, v.color)
        for v in views
    ]
    return float(np.mean(values)) if values else float("nan")


def train(
    gaussians: _core.Gaussians,
    views: list[LoadedView],
    config: MapConfig,
    workdir: Path,
    start: int = 0,
    fingerprint: dict | None = None,
    exposures: list[tuple[float, float]] | None = None,
) -> tuple[_core.Gaussians, dict]:
    """Run the trainer with a progress bar, checkpointing into `workdir/checkpoint` (`save_checkpoint`);
    ``exposures``: the views' (a, b) a resumed run continues from."""
    train_views = [
        _core.TrainView(camera_of(v.intrinsics), v.frame.cam_from_world, v.color, v.depth, v.prior)
        for v in views
    ]
    pseudo = pseudo_targets(views, config.pseudo_views_per_pair)
    settings = config.trainer_options()
    options = settings | {"start_iteration": start}
    trainer = _core.Trainer(
        gaussians,
        train_views,
        pseudo,
        _core.TrainConfig(**settings),
        start_iteration=start,
        exposures=exposures,
    )
    ckpt = workdir / CHECKPOINT
    ckpt.mkdir(exist_ok=True)
    started = time.perf_counter()
    chunk = 25
    with tqdm(total=trainer.iterations, initial=start, desc="train", unit="it") as bar:
        while trainer.iteration < trainer.iterations:
            reports = trainer.run(chunk)
            if not reports:
                break
            last = reports[-1]
            bar.update(len(reports))
            bar.set_postfix(loss=f"{last.loss:.4f}", gaussians=last.num_gaussians)
            if trainer.iteration % config.checkpoint_every < chunk or trainer.iteration == trainer.iterations:
                save_checkpoint(
                    ckpt, trainer.gaussians, trainer.iteration, fingerprint or {}, trainer.exposures
                )
    seconds = time.perf_counter() - started
    done = trainer.iteration - start
    stats = {
        "iterations": trainer.iteration,
        "seconds": seconds,
        "iterations_per_second": done / seconds if seconds > 0 else 0.0,
        "extent": trainer.extent,
        "pseudo_views": len(pseudo),
        "options": options,
    }
    if trainer.exposures is not None:  # per mapping view, in their order: what each view's loss compared
        stats["exposures"] = [[float(a), float(b)] for a, b in trainer.exposures]
    return trainer.gaussians, stats


def save_checkpoint(
    folder: Path,
    gaussians: _core.Gaussians,
    iteration: int,
    fingerprint: dict,
    exposures: list[tuple[float, float]] | None = None,
) -> None:
    """Gaussians as ``gaussians-<iteration>.ply``, then ``state.json`` naming it (so the pair always matches)
    with the views' exposures, then the older PLY is removed."""
    ply = folder / f"gaussians-{iteration:06d}.ply"
    gaussians.save(ply)
    state = {"iteration": iteration, "gaussians": ply.name, "settings": fingerprint}
    if exposures is not None:
        state["exposures"] = [[float(a), float(b)] for a, b in exposures]
    write_json(folder / CHECKPOINT_STATE, state)
    for old in folder.glob("gaussians-*.ply"):
        if old != ply:
            old.unlink(missing_ok=True)


def load_checkpoint(
    folder: Path, fingerprint: dict, iterations: int
) -> tuple[int, _core.Gaussians, list[tuple[float, float]] | None] | None:
    """(iteration, Gaussians, the views' exposures or None) of the checkpoint in ``folder``, or None when
    there is none; a checkpoint made with other settings or inputs, or past ``iterations``, is refused naming
    the difference."""
    state_path = folder / CHECKPOINT_STATE
    if not state_path.is_file():
        return None
    state = read_json(state_path, "checkpoint state")
    if not isinstance(state, dict) or not isinstance(state.get("iteration"), int) or "gaussians" not in state:
        raise InputError(f"{state_path}: damaged checkpoint state; remove {folder.parent} to start over")
    recorded = state.get("settings")
    if not isinstance(recorded, dict):
        recorded = {}
    differences = [
        f"{key}: checkpoint {recorded.get(key)!r}, now {fingerprint[key]!r}"
        for key in fingerprint
        if _jsonable(recorded.get(key)) != _jsonable(fingerprint[key])
    ]
    if differences:
        raise InputError(
            f"--resume: the checkpoint in {folder.parent} was made with other settings or inputs ("
            + "; ".join(differences[:4])
            + (f"; and {len(differences) - 4} more" if len(differences) > 4 else "")
            + "); run without --resume to start over"
        )
    iteration = state["iteration"]
    if iteration > iterations:
        raise InputError(
            f"--resume: the checkpoint is at iteration {iteration}, past --iterations {iterations}"
        )
    exposures = state.get("exposures")
    if exposures is not None:
        pairs = isinstance(exposures, list) and all(
            isinstance(e, list) and len(e) == 2 and all(isinstance(x, float | int) for x in e)
            for e in exposures
        )
        if not pairs:
            raise InputError(f"{state_path}: damaged exposures; remove {folder.parent} to start over")
        exposures = [(float(a), float(b)) for a, b in exposures]
    return iteration, _core.Gaussians.load(folder / str(state["gaussians"])), exposures


def _jsonable(value: object) -> object:
    """``value`` as it reads back from JSON (tuples become lists), for comparing settings."""
    return json.loads(json.dumps(value))


def run_fingerprint(
    dataset_path: Path, fmt: str, dataset_options: dict, mapping: list[Frame], config: MapConfig
) -> dict:
    """What a training run depends on: the dataset, the mapping frames and their poses, every setting that
    changes the result (not how often it checkpoints)."""
    poses = np.stack([f.cam_from_world for f in mapping]).astype(np.float64)
    settings = asdict(config)
    settings.pop("checkpoint_every")
    return {
        "dataset": str(Path(dataset_path).resolve()),
        "format": fmt,
        "dataset_options": _jsonable(dataset_options),
        "mapping_images": [f.name for f in mapping],
        "mapping_poses_sha256": hashlib.sha256(poses.tobytes()).hexdigest(),
        **{k: _jsonable(v) for k, v in settings.items()},
        "trainer": _jsonable(config.trainer_options()),
    }


def build_map(
    dataset_path: Path,
    fmt: str,
    out: Path,
    config: MapConfig,
    *,
    split: dict,
    dataset_options: dict,
    resume: bool = False,
    executor: Executor | None = None,
) -> MapInfo:
    """The whole `logs map` pipeline; returns the written MapInfo.

    Nothing is written before the inputs and the output were checked: ``out`` may only be absent, an empty
    folder or a map directory `logs map` wrote (`Map.output`), and no input may lie inside it. ``executor``
    (`logs.executor`, e.g. Ray tasks with `logs map --ray`) runs the per-image stages: SIFT extraction and the
    multi-view-stereo sweeps; training and everything else run here.
    """
    config.check()
    output = Map.output(out)
    output.check()
    inputs = {"dataset": dataset_path, "--train-list": split.get("train_list")}
    if config.depth not in DEPTH_SOURCES:
        inputs["--depth folder"] = config.depth
    for what, path in inputs.items():
        if path is not None and Path(out).exists() and is_inside(Path(path), Path(out)):
            raise InputError(f"the {what} {path} is inside --out {out}, which would be replaced")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    dataset = load_dataset(dataset_path, fmt, **dataset_options)
    mapping, queries = select_split(dataset, **split)
    if len(mapping) < 2:
        raise InputError(f"{dataset_path}: {len(mapping)} mapping image(s); a map needs at least 2")
    fingerprint = run_fingerprint(dataset_path, fmt, dataset_options, mapping, config)
    checkpoint = output.partial / CHECKPOINT
    if resume:
        if not output.partial.is_dir() or directory_kind(output.partial) != KIND:
            print(
                f"logs map: note: nothing to resume in {output.partial}; starting from iteration 0",
                file=sys.stderr,
            )
        else:
            load_checkpoint(checkpoint, fingerprint, config.iterations)  # refuse a mismatch before any work
    views = load_views(mapping, config)  # reads (and checks) every image before the long stages
    work = output.open(resume=resume)
    timings["dataset"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    sensor_points = config.depth_points and config.depth == "sensor"
    model = triangulate(mapping, work, SfmConfig(depth_points=sensor_points), executor=executor)
    build_retrieval_index(work)
    timings["sfm"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth_grid_views = 0
    if config.depth == "sensor":  # what `logs localize --depth` aligns the query's depth to
        grid = DepthGrid.from_frames(mapping)
        if grid.names:
            grid.save(work)
            depth_grid_views = len(grid.names)
    timings["depth_grid"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    prior_stats = add_geometric_priors(views, model, config, work, executor)
    timings["depth_prior"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    (work / CHECKPOINT).mkdir(exist_ok=True)
    resumed = load_checkpoint(checkpoint, fingerprint, config.iterations) if resume else None
    exposures = None
    if resumed is not None:
        start, gaussians, exposures = resumed
        print(f"resuming from iteration {start}")
    else:
        dense = grid_depth_points(views, config.init_stride) if config.init_stride > 0 else None
        start, gaussians = 0, initial_gaussians(model, config.resolved_sh_degree(views), dense)
    initial_psnr = mean_psnr(gaussians, views) if start == 0 else None
    timings["load"] = time.perf_counter() - t0

    gaussians, train_stats = train(gaussians, views, config, work, start, fingerprint, exposures)
    timings["train"] = train_stats["seconds"]

    t0 = time.perf_counter()
    gaussians.save(work / GAUSSIANS)
    quality = {"psnr_mapping": mean_psnr(gaussians, views), "psnr_mapping_initial": initial_psnr}
    query_views = [f for f in queries if f.cam_from_world is not None]
    if query_views:
        quality["psnr_queries_at_gt"] = mean_psnr(
            gaussians, load_views(query_views, MapConfig(downscale=config.downscale, depth="none"))
        )
    timings["quality"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    map_points = 0
    if config.map_depth_points:
        map_points = add_depth_points(work, mapping, [rendered_depth(gaussians, v) for v in views])
    timings["map_depth_points"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    given = [v.frame.cam_from_world for v in views]
    map_poses, kept_given = map_optimal_poses(
        gaussians, [camera_of(v.intrinsics) for v in views], [v.color for v in views], given
    )
    quality["map_pose_offsets_refused"] = len(kept_given)  # refinement left the basin: given pose kept
    offsets = np.array([pose_errors(m, g) for m, g in zip(map_poses, given, strict=True)])
    quality["map_pose_offset_median"] = float(np.median(offsets[:, 0]))  # map units
    quality["map_pose_offset_median_deg"] = float(np.median(offsets[:, 1]))
    timings["align"] = time.perf_counter() - t0

    info = MapInfo(
        dataset_path=str(Path(dataset_path).resolve()),
        dataset_format=fmt,
        dataset_options=dict(dataset_options),
        mapping=[
            MappingView(v.frame.name, v.frame.intrinsics, v.frame.cam_from_world.tolist(), m.tolist())
            for v, m in zip(views, map_poses, strict=True)
        ],
        query_names=[f.name for f in queries],
        training={
            "downscale": config.downscale,
            "depth": config.depth,
            "depth_prior": prior_stats,
            "sh_degree": gaussians.sh_degree,
            **train_stats,
        },
        quality=quality,
        timings=timings,
        stats={
            "num_gaussians": len(gaussians),
            "num_sfm_points": model.num_points,
            "num_map_depth_points": map_points,
            "num_depth_grid_views": depth_grid_views,
            "num_mapping": len(mapping),
        },
    )
    info.save(work)
    shutil.rmtree(work / CHECKPOINT, ignore_errors=True)
    output.commit()
    return info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="dataset root")
    parser.add_argument(
        "--format", required=True, help="7scenes|cambridge|llff|mipnerf360|colmap|nerfstudio|images (unposed)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="map directory to write (new, empty, or a map written by logs map: nothing else is replaced)",
    )
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--train-list", type=Path, help="file with one mapping image name per line")
    group.add_argument("--train-every", type=positive_int, help="map with every N-th image")
    group.add_argument("--train-count", type=positive_int, help="map with N evenly spaced images")
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="fast | default | full (default: the dataset format's own preset)",
    )
    parser.add_argument(
        "--iterations", type=positive_int, help="training iterations (preset's default otherwise)"
    )
    parser.add_argument(
        "--downscale", type=float_at_least(1.0), help="train on images downscaled by this factor (>= 1)"
    )
    parser.add_argument(
        "--depth",
        help="sensor | none | mvs (multi-view stereo on the mapping views) | sparse (the SfM points' depth) | "
        "DIR of depth priors (default: the format's preset: sensor for RGB-D formats, mvs for the others)",
    )
    parser.add_argument(
        "--pseudo-views", type=non_negative_int, help="pseudo views between consecutive mapping views"
    )
    parser.add_argument(
        "--lambda-depth",
        type=non_negative_float,
        help="weight of the sensor-depth L1 loss (default: 0.5; METHOD: 0.05)",
    )
    parser.add_argument("--depth-points", action="store_true", help="add sensor-depth points to the SfM init")
    parser.add_argument(
        "--sh-degree",
        type=int,
        choices=range(4),
        metavar="{0,1,2,3}",
        help="spherical-harmonics degree of the colours (default: 1 with sensor depth, else 3 as 3DGS)",
    )
    parser.add_argument("--fx", type=positive_float, help="override focal length (7scenes: default 525)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from its checkpoint (same inputs and settings, else refused)",
    )
    parser.add_argument("--seed", type=int, default=0)
    distributed.add_map_arguments(parser)


def run(args: argparse.Namespace) -> int:
    base = PRESETS[args.preset] if args.preset else FORMAT_PRESETS.get(args.format, PRESETS["default"])

    def given(value: object, default: object) -> object:
        return default if value is None else value

    config = MapConfig(
        iterations=given(args.iterations, base.iterations),
        downscale=given(args.downscale, base.downscale),
        depth=given(args.depth, base.depth),
        pseudo_views_per_pair=given(args.pseudo_views, base.pseudo_views_per_pair),
        lambda_depth=given(args.lambda_depth, base.lambda_depth),
        sh_degree=given(args.sh_degree, base.sh_degree),
        checkpoint_every=base.checkpoint_every,
        depth_points=args.depth_points,
        seed=args.seed,
    )
    if config.depth not in DEPTH_SOURCES and not Path(config.depth).is_dir():
        raise InputError(
            f"--depth must be sensor, none, mvs, sparse or a folder of depth priors; {config.depth!r} is none"
        )
    if args.train_list is not None:
        read_text(args.train_list, "train list")  # missing or unreadable: say so before any work
    split = {"train_list": args.train_list, "train_every": args.train_every, "train_count": args.train_count}
    split = {k: v for k, v in split.items() if v is not None}
    options: dict = {}
    if args.fx is not None:
        if args.format != "7scenes":
            raise InputError("--fx applies to the 7scenes format only")
        options["intrinsics"] = (args.fx, args.fx, 320.0, 240.0)
    try:
        with distributed.map_executor(args) as executor:  # None without --ray
            info = build_map(
                args.path,
                args.format,
                args.out,
                config,
                split=split,
                dataset_options=options,
                resume=args.resume,
                executor=executor,
            )
    except (KeyboardInterrupt, Terminated):
        partial = Map.output(args.out).partial
        if (partial / CHECKPOINT / CHECKPOINT_STATE).is_file():
            print(f"logs map: the unfinished map is kept in {partial}; run again with --resume to continue")
        raise
    q = info.quality
    print(
        f"map written to {args.out}: {info.stats['num_gaussians']} Gaussians from {info.stats['num_sfm_points']} "
        f"SfM points, {info.training['iterations']} iterations in {info.timings['train']:.0f} s "
        f"({info.training['iterations_per_second']:.1f} it/s); PSNR mapping {q['psnr_mapping']:.2f} dB"
        + (f", queries at GT {q['psnr_queries_at_gt']:.2f} dB" if "psnr_queries_at_gt" in q else "")
    )
    return 0
