"""Geometric refinement of RGB-D queries: point-to-plane ICP of the query's sensor depth against the sensor
depth of the mapping views that see the same surfaces (`logs localize --depth`, after photometric refinement).

Why: between the views of a few-shot map the Gaussians are off by about 2 cm (on redkitchen's 10-frame map,
Gauss-Newton started at a query's true pose drifts 1.8 cm), so photometric refinement cannot get closer than
that. The mapping views' own sensor depth, placed with their given poses, is the scene's geometry to a few
millimetres wherever they saw it, and it is in the frame of the given poses. Aligning the query's depth to it
is KinectFusion's tracking step (projective association, point-to-plane, Newcombe et al. 2011) against a
handful of keyframes instead of a fused volume. Measured in docs/benchmarks.md.

Contract:
- `DepthGrid.from_frames(frames, stride)` (at mapping time): for each mapping frame with sensor depth, its depth
  at every ``stride``-th pixel of its colour grid and the surface normal there (camera frame, from the full
  resolution depth's neighbours), 0 where the depth is missing or at a depth edge. `save(map_dir)` writes
  ``depth_grid.npz`` atomically; `DepthGrid.load(path)` checks every array (`MapFormatError` naming the file).
- `grid_views(grid, poses)`: the grid's views with their given poses and intrinsics from map.json (a view
  map.json does not have, or a grid of the wrong size, is a `MapFormatError`), handed to the core once
  (`_core.DepthViews`), which runs the ICP; `checked_views` the same as `GridView`s, without the core.
- `refine_with_depth(views, depth, intrinsics, cam_from_world, config)`: the query's depth (its own
  colour grid, metres) sampled every `DepthIcpConfig.query_stride` pixels, placed with ``cam_from_world``; the
  `DepthIcpConfig.views` mapping views that see most of it; then Gauss-Newton on the robust (Huber)
  point-to-plane distances of projective correspondences, within a distance gate that shrinks from
  `DepthIcpConfig.gates` (`logs_core::icp`, whose contract says exactly how). The result is the corrected
  pose, or the input pose with a reason when there is too little overlap or the correction is larger than a
  refinement step can be trusted to be.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from logs import _core
from logs.datasets.base import Frame, Intrinsics
from logs.datasets.images import load_frame_depth
from logs.errors import InputError, MapFormatError
from logs.fileio import atomic_path, read_npz
from logs.geometry import camera_center, camera_of, rotation_angle
from logs.mapdir import DEPTH_GRID

EDGE_FRACTION = 0.05  # a pixel whose neighbours' depth differs by more than this fraction is on an edge
# A gate's iterations stop at a step below this (radians, and this fraction of the query's median depth):
# far below the sensor's noise (0.1 mm at 2 m, 0.003°).
CONVERGED_STEP = 5e-5


@dataclass
class DepthIcpConfig:
    query_stride: int = 8  # query depth pixels used: every 8th of 640x480 (4.8k points)
    # Mapping views aligned against: the ones that see the most of the query. Chosen on the validation queries
    # of both redkitchen maps (docs/benchmarks.md): 2 better than 1, 3, 4 or 6 on the 50-frame map (more views
    # bring in the given poses' drift between distant frames); on 10 frames 0.06-0.16 cm behind 3 or 4.
    views: int = 2
    # Correspondence distance gates in map units: metres, as every map made with sensor depth is metric.
    gates: tuple[float, ...] = (0.10, 0.05, 0.03)
    iterations_per_gate: int = 10
    min_correspondences: int = 200
    max_translation_fraction: float = 0.05  # of the query's median depth: a larger correction is refused
    max_rotation_deg: float = 3.0
    huber: float = 1.5  # Huber threshold in robust standard deviations of the residuals


@dataclass
class DepthAlignment:
    applied: bool
    reason: str | None
    cam_from_world: np.ndarray  # the corrected pose, or the input pose when not applied
    views: list[str] = field(default_factory=list)
    correspondences: int = 0
    iterations: int = 0
    rms_residual: float = 0.0  # weighted point-to-plane RMS at the end (map units)
    moved: float = 0.0  # camera-centre correction (map units)
    moved_deg: float = 0.0

    def record(self) -> dict:
        """What was done, for the diagnostics (the pose is the refinement's own, when applied)."""
        out = asdict(self)
        del out["cam_from_world"]
        return out


def normals_and_points(depth: np.ndarray, k: Intrinsics, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points ``[h, w, 3]`` and unit normals ``[h, w, 3]`` at the pixels ``stride·i + stride//2``
    of a depth image, both zero where the depth or a neighbour's is missing or the pixel is on a depth edge.
    Normals from the cross product of the central differences of the full-resolution back-projection."""
    if depth.shape != (k.height, k.width):
        raise InputError(f"depth is {depth.shape[::-1]}, its intrinsics say {k.width}x{k.height}")
    vs = np.arange(stride // 2, k.height, stride)
    us = np.arange(stride // 2, k.width, stride)
    v, u = np.meshgrid(vs, us, indexing="ij")
    vm, vp = np.clip(v - 1, 0, k.height - 1), np.clip(v + 1, 0, k.height - 1)
    um, up = np.clip(u - 1, 0, k.width - 1), np.clip(u + 1, 0, k.width - 1)

    def back(vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        z = depth[vv, uu].astype(np.float64)
        return np.stack([(uu + 0.5 - k.cx) / k.fx * z, (vv + 0.5 - k.cy) / k.fy * z, z], axis=-1)

    centre, left, right, up_, down = back(v, u), back(v, um), back(v, up), back(vm, u), back(vp, u)
    normal = np.cross(right - left, down - up_)
    norm = np.linalg.norm(normal, axis=-1)
    z = centre[..., 2]
    ok = (z > 0) & (norm > 0)
    for other in (left, right, up_, down):
        ok &= (other[..., 2] > 0) & (np.abs(other[..., 2] - z) < EDGE_FRACTION * z)
    normal = np.where(ok[..., None], normal / np.where(norm > 0, norm, 1.0)[..., None], 0.0)
    return np.where(ok[..., None], centre, 0.0), normal


@dataclass
class DepthGrid:
    """The mapping views' sampled sensor depth and normals (camera frames), what `refine_with_depth` aligns to."""

    names: list[str]
    stride: int
    depth: list[np.ndarray]  # per view [h, w] float32, 0 = none
    normals: list[np.ndarray]  # per view [h, w, 3] float32 unit (camera frame), 0 where depth is 0

    @staticmethod
    def from_frames(frames: Sequence[Frame], stride: int = 4) -> DepthGrid:
        names, depths, normals = [], [], []
        for frame in frames:
            if frame.depth_path is None:
                continue
            points, normal = normals_and_points(load_frame_depth(frame), frame.intrinsics, stride)
            names.append(frame.name)
            depths.append(points[..., 2].astype(np.float32))
            normals.append(normal.astype(np.float32))
        return DepthGrid(names, stride, depths, normals)

    def save(self, map_dir: str | os.PathLike[str]) -> Path:
        """Write ``map_dir/depth_grid.npz`` atomically (normals as int8, 1/127 steps); returns its path."""
        path = Path(map_dir) / DEPTH_GRID
        shapes = np.array([d.shape for d in self.depth], dtype=np.int64).reshape(-1, 2)
        flat_depth = (
            np.concatenate([d.ravel() for d in self.depth]) if self.depth else np.zeros(0, np.float32)
        )
        flat_normals = (
            np.concatenate([n.reshape(-1, 3) for n in self.normals]) if self.normals else np.zeros((0, 3))
        )
        with atomic_path(path) as tmp, tmp.open("wb") as f:
            np.savez(
                f,
                names=np.array(self.names, dtype=str),
                stride=np.array(self.stride),
                shapes=shapes,
                depth=flat_depth.astype(np.float32),
                normals=np.round(flat_normals * 127.0).astype(np.int8),
            )
        return path

    @staticmethod
    def load(path: str | os.PathLike[str]) -> DepthGrid:
        path = Path(path)
        arrays = read_npz(path, ("names", "stride", "shapes", "depth", "normals"), "depth grid")
        names, stride, shapes = arrays["names"], arrays["stride"], arrays["shapes"]
        depth, normals = arrays["depth"], arrays["normals"]
        ok = (
            names.ndim == 1
            and names.dtype.kind == "U"
            and len(set(names.tolist())) == len(names)
            and stride.shape == ()
            and stride.dtype.kind == "i"
            and int(stride) >= 1
            and shapes.shape == (len(names), 2)
            and shapes.dtype.kind == "i"
            and bool((shapes > 0).all())
            and depth.ndim == 1
            and depth.dtype == np.float32
            and normals.shape == (len(depth), 3)
            and normals.dtype == np.int8
            and int(np.prod(shapes, axis=1).sum()) == len(depth)
            and bool(np.isfinite(depth).all())
            and bool((depth >= 0).all())
        )
        if not ok:
            raise MapFormatError(
                f"{path}: damaged depth grid (names {names.shape}, stride {stride!r}, shapes {shapes.shape}, "
                f"depth {depth.shape} {depth.dtype}, normals {normals.shape} {normals.dtype})"
            )
        starts = np.concatenate([[0], np.cumsum(np.prod(shapes, axis=1))])
        depths, norms = [], []
        for (h, w), a, b in zip(shapes, starts[:-1], starts[1:], strict=True):
            depths.append(depth[a:b].reshape(h, w))
            n = normals[a:b].astype(np.float32).reshape(h, w, 3) / 127.0
            length = np.linalg.norm(n, axis=-1, keepdims=True)
            norms.append(np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0).astype(np.float32))
        return DepthGrid([str(n) for n in names], int(stride), depths, norms)


@dataclass
class GridView:
    """One mapping view of a `DepthGrid` with its given pose and colour intrinsics (what association needs)."""

    name: str
    cam_from_world: np.ndarray
    intrinsics: Intrinsics
    stride: int  # the grid's samples are the pixels stride·i + stride//2 of the colour grid
    depth: np.ndarray
    normals: np.ndarray


@dataclass(frozen=True)
class GridViews:
    """A map's grid views as the core holds them for the ICP (built once per map), and their names."""

    names: list[str]
    core: _core.DepthViews

    def __len__(self) -> int:
        return len(self.names)


def grid_views(grid: DepthGrid, poses: dict[str, tuple[np.ndarray, Intrinsics]]) -> GridViews:
    """The grid's views with their pose and intrinsics (``poses``: by name, from map.json), handed to the core
    (which keeps the only copy of their depth)."""
    views = checked_views(grid, poses)
    core = _core.DepthViews(
        [v.depth for v in views],
        [v.normals for v in views],
        [camera_of(v.intrinsics) for v in views],
        [v.cam_from_world for v in views],
        grid.stride,
    )
    return GridViews([v.name for v in views], core)


def checked_views(grid: DepthGrid, poses: dict[str, tuple[np.ndarray, Intrinsics]]) -> list[GridView]:
    """The grid's views with their pose and intrinsics, each checked against map.json."""
    missing = [n for n in grid.names if n not in poses]
    if missing:
        raise MapFormatError(f"{DEPTH_GRID}: view {missing[0]!r} is not a mapping view of map.json")
    views = []
    for name, depth, normals in zip(grid.names, grid.depth, grid.normals, strict=True):
        pose, k = poses[name]
        expected = (
            len(range(grid.stride // 2, k.height, grid.stride)),
            len(range(grid.stride // 2, k.width, grid.stride)),
        )
        if depth.shape != expected:
            raise MapFormatError(
                f"{DEPTH_GRID}: view {name!r} is {depth.shape}, its {k.width}x{k.height} image at stride "
                f"{grid.stride} gives {expected}"
            )
        views.append(GridView(name, np.asarray(pose, dtype=np.float64), k, grid.stride, depth, normals))
    return views


def query_points(depth: np.ndarray, intrinsics: Intrinsics, stride: int) -> np.ndarray:
    """``[N, 3]`` camera-frame points of a query's depth at every ``stride``-th pixel where it has a sample."""
    points, _ = normals_and_points(depth, intrinsics, stride)
    cam_points = points.reshape(-1, 3)
    return cam_points[cam_points[:, 2] > 0]


def align_points(
    views: GridViews, cam_points: np.ndarray, cam_from_world: np.ndarray, config: DepthIcpConfig
) -> _core.IcpResult:
    """The core's ICP of ``cam_points`` (`query_points`) from ``cam_from_world`` with ``config``'s settings."""
    return views.core.align(
        cam_points,
        cam_from_world,
        views=config.views,
        gates=list(config.gates),
        iterations_per_gate=config.iterations_per_gate,
        min_correspondences=config.min_correspondences,
        huber=config.huber,
        converged_translation=CONVERGED_STEP * float(np.median(cam_points[:, 2])),
        converged_rotation=CONVERGED_STEP,
    )


def refine_with_depth(
    views: GridViews,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    cam_from_world: np.ndarray,
    config: DepthIcpConfig | None = None,
) -> DepthAlignment:
    """Point-to-plane ICP of a query's depth (on its colour grid, ``intrinsics``) from ``cam_from_world``
    against the mapping views' depth grid; see the module docstring."""
    config = config or DepthIcpConfig()
    start = np.asarray(cam_from_world, dtype=np.float64)
    cam_points = query_points(depth, intrinsics, config.query_stride)

    def refused(reason: str, **extra: object) -> DepthAlignment:
        return DepthAlignment(False, reason, start, **extra)  # type: ignore[arg-type]

    if len(cam_points) < config.min_correspondences:
        return refused(f"the query depth has {len(cam_points)} usable samples")
    depth_scale = float(np.median(cam_points[:, 2]))
    found = align_points(views, cam_points, start, config)
    names = [views.names[i] for i in found.views]
    if found.status == "too_little_overlap":
        return refused("too little overlap with the mapping views' depth", views=names)
    if found.status == "too_few_correspondences":
        return refused(
            f"{found.found} correspondences within {found.gate:g}", views=names, iterations=found.iterations
        )
    result = np.asarray(found.cam_from_world, dtype=np.float64)
    used, iterations, rms = found.correspondences, found.iterations, found.rms_residual
    moved = float(np.linalg.norm(camera_center(result) - camera_center(start)))
    moved_deg = float(np.degrees(rotation_angle(result[:3, :3] @ start[:3, :3].T)))
    stats = {"views": names, "correspondences": used, "iterations": iterations, "rms_residual": rms}
    limit = config.max_translation_fraction * depth_scale
    if moved > limit or moved_deg > config.max_rotation_deg:
        return refused(
            f"the correction ({moved:.3g} / {moved_deg:.2f} deg) exceeds {limit:.3g} / "
            f"{config.max_rotation_deg:g} deg",
            moved=moved,
            moved_deg=moved_deg,
            **stats,
        )
    return DepthAlignment(True, None, result, moved=moved, moved_deg=moved_deg, **stats)  # type: ignore[arg-type]
