"""The 3D view's scene model: what `logs view` shows, as plain data (numpy arrays and dataclasses).

`build_scene(map, poses=..., diagnostics=..., ground_truth=..., max_splats=...)` gathers everything the viewer
draws and nothing it draws with; it never imports viser (the adapter `logs.view.server` puts a `Scene` on a
viser server), so a notebook or a test can build and inspect a scene without a browser.

Contract:
- **Splats** (`Splats`): the map's Gaussians as the splat renderer wants them: centres ``[M, 3]``,
  covariances ``R diag(exp(log_scales))² Rᵀ`` ``[M, 3, 3]`` (R from the normalised wxyz quaternion), colours
  from SH degree 0 only, ``clip(0.5 + SH_C0 · sh[:, 0], 0, 1)`` ``[M, 3]``, and opacities
  ``sigmoid(raw_opacities)`` ``[M, 1]``, all float32. A map of more than ``max_splats`` Gaussians
  (`MAX_SPLATS` by default; None = all) is shown through a random subset of ``max_splats`` of them (fixed
  seed, so the same map always gives the same subset); ``Splats.total`` keeps the map's count.
- **Frustums** (`Frustum`): one per mapping view (``kind="mapping"``, grey, with the view's image when the
  map's dataset can be read), one per query with a final pose (``"query"``, coloured by its error when
  ground truth is given) and one per query with a PnP pose (``"pnp"``). Poses are ``cam_from_world``;
  `Frustum.world_pose` gives the camera-to-world rotation (wxyz) and the camera centre, which is what
  viewers place a camera with (OpenCV axes, as viser's frustums use).
- **Queries** (`QueryView`): every query named by the poses, the diagnostics or the ground truth (names
  matched after `strip_image_suffix`). The final pose is the pose file's (``poses``), else the diagnostics
  record's ``cam_from_world`` of an ``ok`` record; the PnP pose is the record's ``coarse_cam_from_world``.
  A query without a final pose is a failure (`Scene.failures`, with the record's reason; a ground-truth
  query that neither the poses nor the diagnostics name is ``missing``). ``segments`` join each query's
  PnP camera centre to its final one, and `QueryView.moved_t` / ``moved_r`` say how far refinement moved it.
- **Colours by error**: with ground truth, a query's colour is the first of ``error_bins`` (translation in
  the map's units, metres for metric datasets, and degrees; `DEFAULT_ERROR_BINS` = 1 cm/1°, 2 cm/2°,
  5 cm/5°) that holds both its errors, else the "worse" colour; a query the ground truth does not know gets
  the "no ground truth" colour. `Scene.legend` lists every colour used with its label and count.
- **View**: ``up`` (the mean "up" of the mapping cameras, i.e. minus their y axes), a default eye position
  and target that show the whole map, and a frustum size from the mapping cameras' spacing.
- Nothing here reads pixels: images are paths (`Frustum.image_path`), read by the adapter.
  `query_overlay` renders the report's overlay image (`logs.report.render_overlay`) of one query.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from logs.datasets import Frame, Intrinsics, strip_image_suffix
from logs.errors import InputError, LogsError
from logs.evaluate import pose_errors
from logs.geometry import SH_C0, camera_center, check_pose, rotation_angle, rotmat_to_quat
from logs.status import STATUS_FAILED, STATUS_OK, STATUS_UNCERTAIN

if TYPE_CHECKING:
    from logs.diagnostics import DiagnosticsRecord
    from logs.eval_inputs import Diagnostics, GroundTruth
    from logs.mapdir import Map

MAX_SPLATS = 300_000  # Gaussians shown at most; larger maps are shown through a random subset
SUBSET_SEED = 0
# (translation in the map's units, rotation in degrees): a query's colour is the first bin holding both errors
DEFAULT_ERROR_BINS: tuple[tuple[float, float], ...] = ((0.01, 1.0), (0.02, 2.0), (0.05, 5.0))
BIN_COLORS: tuple[tuple[int, int, int], ...] = ((0, 150, 60), (130, 175, 0), (245, 125, 0))
WORSE_COLOR = (200, 0, 30)
NO_GT_COLOR = (30, 100, 230)  # a query without ground truth (or every query when none is given)
PNP_COLOR = (160, 60, 200)
MAPPING_COLOR = (120, 120, 120)
SEGMENT_COLOR = (30, 30, 30)

STATUS_MISSING = "missing"


@dataclass
class Splats:
    """The Gaussians as drawn: float32 arrays of ``count`` splats (of ``total`` in the map)."""

    centers: np.ndarray  # [M, 3]
    covariances: np.ndarray  # [M, 3, 3]
    rgbs: np.ndarray  # [M, 3] in [0, 1]
    opacities: np.ndarray  # [M, 1] in [0, 1]
    total: int  # Gaussians in the map
    unseen: int = 0  # Gaussians left out because no mapping camera sees their centre

    @property
    def count(self) -> int:
        return int(self.centers.shape[0])

    @property
    def subsampled(self) -> bool:
        """Fewer are shown than the mapping cameras see: a random subset (``max_splats``)."""
        return self.count < self.total - self.unseen


@dataclass(frozen=True)
class Frustum:
    """One camera to draw: ``cam_from_world`` [4, 4], its intrinsics, colour (RGB 0..255) and label."""

    name: str
    kind: str  # "mapping" | "query" | "pnp"
    cam_from_world: np.ndarray
    intrinsics: Intrinsics
    color: tuple[int, int, int]
    label: str
    image_path: Path | None = None

    def world_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(wxyz quaternion of the camera-to-world rotation ``Rᵀ``, camera centre ``-Rᵀ t``) in the world."""
        rotation = np.asarray(self.cam_from_world, dtype=np.float64)[:3, :3]
        return rotmat_to_quat(rotation.T), camera_center(self.cam_from_world)

    @property
    def fov(self) -> float:
        """Vertical field of view in radians, ``2 atan(H / (2 fy))``."""
        return 2.0 * math.atan(self.intrinsics.height / (2.0 * self.intrinsics.fy))

    @property
    def aspect(self) -> float:
        """Width over height."""
        return self.intrinsics.width / self.intrinsics.height


@dataclass
class QueryView:
    """One query: its status, final / PnP / ground-truth poses, errors and how far refinement moved it."""

    name: str
    status: str  # "ok" (has a final pose), "uncertain" (a pose below the confidence threshold), "failed"
    # (localize gave none), "missing" (no pose, no record)
    reason: str | None
    cam_from_world: np.ndarray | None  # final pose
    pnp_cam_from_world: np.ndarray | None
    gt_cam_from_world: np.ndarray | None
    intrinsics: Intrinsics
    image_path: Path | None
    color: tuple[int, int, int]
    category: str  # the legend label of its colour
    t_err: float | None = None  # final pose vs ground truth (map units, degrees)
    r_err: float | None = None
    pnp_t_err: float | None = None
    pnp_r_err: float | None = None
    moved_t: float | None = None  # PnP -> final
    moved_r: float | None = None
    record: dict = field(default_factory=dict)  # the diagnostics record, if any

    def markdown(self) -> str:
        """A few lines describing the query (status, errors, movement, inliers) for the viewer's panel."""
        lines = [f"**{self.name}**: {self.status}" + (f" ({self.reason})" if self.reason else "")]
        if self.t_err is not None:
            lines.append(f"refined: {_cm(self.t_err)}, {self.r_err:.2f}° from the ground truth")
        if self.pnp_t_err is not None:
            lines.append(f"PnP: {_cm(self.pnp_t_err)}, {self.pnp_r_err:.2f}° from the ground truth")
        if self.moved_t is not None:
            lines.append(f"moved PnP → refined: {_cm(self.moved_t)}, {self.moved_r:.2f}°")
        inliers = self.record.get("num_inliers")
        if inliers is not None:
            lines.append(f"PnP inliers: {inliers} of {self.record.get('num_correspondences', '?')}")
        refinement = self.record.get("refinement")
        if isinstance(refinement, dict) and "accepted" in refinement:
            lines.append(f"refinement accepted: {refinement['accepted']}")
        return "\n\n".join(lines)


@dataclass(frozen=True)
class LegendEntry:
    label: str
    color: tuple[int, int, int]
    count: int


@dataclass
class Scene:
    """Everything `logs view` shows (see the module docstring)."""

    title: str
    splats: Splats
    mapping: list[Frustum]
    queries: list[QueryView]
    query_frustums: list[Frustum]  # one per query with a final pose
    pnp_frustums: list[Frustum]  # one per query with a PnP pose
    segments: np.ndarray  # [K, 2, 3]: PnP camera centre -> final camera centre
    segment_names: list[str]
    legend: list[LegendEntry]
    failures: list[tuple[str, str]]  # (name, reason)
    up: np.ndarray  # [3] unit vector
    look_at: np.ndarray  # [3]
    eye: np.ndarray  # [3]
    frustum_scale: float
    has_ground_truth: bool = False
    notes: list[str] = field(default_factory=list)

    def query(self, name: str) -> QueryView:
        for q in self.queries:
            if q.name == name:
                return q
        raise InputError(f"no query {name!r} in the scene")

    def summary_markdown(self) -> str:
        s = self.splats
        splats = f"{s.count:,} splats"
        if s.count < s.total:
            why = [f"{s.unseen:,} that no mapping camera sees left out"] if s.unseen else []
            if s.subsampled:
                why.append(f"a random subset: at most {s.count:,} are shown")
            splats += f" of {s.total:,} ({'; '.join(why)})"
        lines = [f"**{self.title}**: {splats}; {len(self.mapping)} mapping views"]
        placed = len(self.query_frustums)
        if self.queries:
            text = f"{placed} of {len(self.queries)} queries placed"
            moved = [(q.moved_t, q.moved_r) for q in self.queries if q.moved_t is not None]
            if moved:
                t, r = np.median(np.array(moved, dtype=np.float64), axis=0)
                text += f"; median PnP → refined {_cm(float(t))}, {float(r):.2f}°"
            lines.append(text)
        return "\n\n".join(lines)


def _cm(metres: float) -> str:
    return f"{100.0 * metres:.2f} cm"


# ----------------------------------------------------------------------------------------------------------
# Splats
# ----------------------------------------------------------------------------------------------------------


def quats_to_rotmats(quats: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] of wxyz quaternions [N, 4] (normalised here; zero ones give identity)."""
    q = np.asarray(quats, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(norm > 0.0, q / np.where(norm > 0.0, norm, 1.0), [1.0, 0.0, 0.0, 0.0])
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def seen_by(
    points: np.ndarray, views: Sequence[tuple[np.ndarray, Intrinsics]], near: float = 0.0
) -> np.ndarray:
    """bool [N]: the point projects inside the image of at least one of the (cam_from_world, intrinsics)
    views, in front of it (camera z > ``near``)."""
    x = np.asarray(points, dtype=np.float64)
    seen = np.zeros(len(x), dtype=bool)
    for cam_from_world, intr in views:
        pose = np.asarray(cam_from_world, dtype=np.float64)
        cam = x @ pose[:3, :3].T + pose[:3, 3]
        z = cam[:, 2]
        front = z > near
        safe = np.where(front, z, 1.0)
        u = intr.fx * cam[:, 0] / safe + intr.cx
        v = intr.fy * cam[:, 1] / safe + intr.cy
        seen |= front & (u >= 0.0) & (u <= intr.width) & (v >= 0.0) & (v <= intr.height)
    return seen


def splats_from_gaussians(
    gaussians: object, max_splats: int | None = MAX_SPLATS, keep: np.ndarray | None = None
) -> Splats:
    """`Splats` of a ``_core.Gaussians`` (or anything with its array attributes); see the module docstring.
    ``keep`` (bool [N]) restricts them to some Gaussians before the subset is drawn."""
    means = np.asarray(gaussians.means, dtype=np.float32)
    total = int(means.shape[0])
    if max_splats is not None and max_splats < 1:
        raise InputError(f"max_splats must be at least 1, got {max_splats}")
    index = np.arange(total) if keep is None else np.flatnonzero(keep)
    if max_splats is not None and len(index) > max_splats:
        rng = np.random.default_rng(SUBSET_SEED)
        index = np.sort(rng.choice(index, size=max_splats, replace=False))
    rot = quats_to_rotmats(np.asarray(gaussians.quats)[index])
    scales = np.exp(np.asarray(gaussians.log_scales, dtype=np.float64)[index])
    covariances = np.einsum("nij,nj,nkj->nik", rot, scales**2, rot)
    dc = np.asarray(gaussians.sh, dtype=np.float32)[index, 0, :]
    raw = np.asarray(gaussians.raw_opacities, dtype=np.float64)[index]
    return Splats(
        centers=np.ascontiguousarray(means[index]),
        covariances=covariances.astype(np.float32),
        rgbs=np.clip(0.5 + SH_C0 * dc, 0.0, 1.0).astype(np.float32),
        opacities=(1.0 / (1.0 + np.exp(-raw))).astype(np.float32)[:, None],
        total=total,
        unseen=0 if keep is None else total - int(np.count_nonzero(keep)),
    )


# ----------------------------------------------------------------------------------------------------------
# Queries
# ----------------------------------------------------------------------------------------------------------


def _by_name(items: Mapping[str, object] | None, what: str) -> dict:
    from logs.eval_inputs import normalize_names

    return normalize_names(dict(items or {}), what)


def _pose(value: np.ndarray | None, what: str) -> np.ndarray | None:
    return None if value is None else check_pose(value, what)


def bin_labels(error_bins: Sequence[tuple[float, float]]) -> list[str]:
    """Legend labels of the bins (``"< 1 cm, 1°"``) and of the "worse" colour, in order."""
    labels = [f"< {100.0 * t:g} cm, {r:g}°" for t, r in error_bins]
    t, r = error_bins[-1]
    return [*labels, f"≥ {100.0 * t:g} cm or {r:g}°"]


def _bin_colors(count: int) -> list[tuple[int, int, int]]:
    if count <= len(BIN_COLORS):
        return list(BIN_COLORS[:count])
    # More bins than named colours: interpolate green -> orange.
    a, b = np.array(BIN_COLORS[0], float), np.array(BIN_COLORS[-1], float)
    return [tuple(int(round(v)) for v in a + (b - a) * i / (count - 1)) for i in range(count)]


def _classify(
    t_err: float, r_err: float, error_bins: Sequence[tuple[float, float]]
) -> tuple[str, tuple[int, int, int]]:
    labels = bin_labels(error_bins)
    colors = _bin_colors(len(error_bins))
    for (t, r), label, color in zip(error_bins, labels, colors, strict=False):
        if t_err < t and r_err < r:
            return label, color
    return labels[-1], WORSE_COLOR


def _check_bins(error_bins: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    bins = [(float(t), float(r)) for t, r in error_bins]
    if not bins or not all(t > 0 and r > 0 and math.isfinite(t) and math.isfinite(r) for t, r in bins):
        raise InputError(f"error_bins must be positive (translation, degrees) pairs, got {error_bins!r}")
    return bins


# ----------------------------------------------------------------------------------------------------------
# The scene
# ----------------------------------------------------------------------------------------------------------


def _map_frames(map_: Map, notes: list[str]) -> dict[str, Frame]:
    """The frames of the map's dataset by suffix-stripped name ({} with a note when it cannot be read)."""
    from logs.eval_inputs import map_dataset

    info = map_.info
    try:
        frames = map_dataset(info).by_name()
    except (OSError, LogsError) as err:
        notes.append(f"no images: the map's dataset {info.dataset_path} cannot be read ({err})")
        return {}
    return _by_name(frames, f"dataset {info.dataset_path}")


def _view_geometry(
    mapping: Sequence[np.ndarray], points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(up, look_at, eye, frustum scale) from the mapping poses and the splat centres.

    The eye is behind and above the mapping cameras, looking the way they look on average: the map is seen
    from about where it was captured (from far outside, a few-shot map is mostly its large background
    splats), with the cameras in front of the eye."""
    rotations = np.array([np.asarray(p)[:3, :3] for p in mapping])
    centres = np.array([camera_center(p) for p in mapping])
    up = -rotations[:, 1, :].mean(axis=0)  # camera y points down: "up" is minus the y axes, in the world
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-9 else np.array([0.0, 0.0, 1.0])
    forward = rotations[:, 2, :].mean(axis=0)  # the cameras' mean viewing direction
    forward -= forward.dot(up) * up
    if np.linalg.norm(forward) < 1e-6:  # cameras looking straight down (or up): any horizontal direction
        forward = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    forward /= np.linalg.norm(forward)
    middle = centres.mean(axis=0)
    finite = points[np.isfinite(points).all(axis=1)]
    ahead = (finite - middle) @ forward
    depth = float(np.median(ahead[ahead > 0])) if np.any(ahead > 0) else 1.0
    spread = float(np.linalg.norm(np.ptp(centres, axis=0))) if len(centres) > 1 else 0.0
    reach = max(depth, spread, 1e-3)
    look_at = middle + 0.5 * depth * forward
    eye = middle - 0.9 * reach * forward + 0.5 * reach * up
    if len(centres) > 1:
        d = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        spacing = float(np.median(d.min(axis=1)))
    else:
        spacing = 0.05 * reach
    scale = float(np.clip(0.8 * spacing, 0.02 * reach, 0.08 * reach))
    return up, look_at, eye, scale


def build_scene(
    map: Map,  # noqa: A002 - the name the API documents
    poses: Mapping[str, np.ndarray] | None = None,
    diagnostics: Diagnostics | Mapping[str, dict] | None = None,
    ground_truth: GroundTruth | Mapping[str, np.ndarray] | None = None,
    *,
    max_splats: int | None = MAX_SPLATS,
    error_bins: Sequence[tuple[float, float]] = DEFAULT_ERROR_BINS,
    frames: Mapping[str, Frame] | None = None,
    dataset_images: bool = True,
    only_seen: bool = True,
) -> Scene:
    """The `Scene` of a map and, optionally, localized queries (see the module docstring).

    ``poses`` is ``{name: cam_from_world}`` (as `logs.poses.read_poses` returns), ``diagnostics`` a
    `logs.eval_inputs.Diagnostics` or ``{name: record}`` (`logs.diagnostics` records or their JSON objects),
    ``ground_truth`` a `GroundTruth` (its frames also give query images) or ``{name: cam_from_world}``. ``frames`` adds images and intrinsics by name; with
    ``dataset_images`` the map's own dataset is read for the mapping images (and query images it holds).
    ``only_seen`` leaves out the Gaussians no mapping camera sees (`seen_by`).
    """
    bins = _check_bins(error_bins)
    notes: list[str] = []
    info = map.info
    gaussians = map.gaussians
    keep = None
    if only_seen:
        keep = seen_by(np.asarray(gaussians.means), [(v.pose(), v.intrinsics) for v in info.mapping])
    splats = splats_from_gaussians(gaussians, max_splats, keep)

    gt_frames: dict[str, Frame] = {}
    if ground_truth is None:
        gt_poses: dict[str, np.ndarray] = {}
    elif isinstance(ground_truth, Mapping):
        gt_poses = _by_name(ground_truth, "ground truth")
    else:
        gt_poses = _by_name(ground_truth.poses, "ground truth")
        gt_frames = dict(ground_truth.frames)
    known: dict[str, Frame] = _map_frames(map, notes) if dataset_images else {}
    known.update(gt_frames)
    known.update(_by_name(frames, "frames"))

    # Mapping cameras.
    mapping = []
    for view in info.mapping:
        frame = known.get(strip_image_suffix(view.name))
        mapping.append(
            Frustum(
                view.name,
                "mapping",
                view.pose(),
                view.intrinsics,
                MAPPING_COLOR,
                f"mapping view {view.name}",
                frame.image_path if frame is not None else None,
            )
        )

    # Queries.
    estimates = {k: check_pose(v, f"pose of {k!r}") for k, v in _by_name(poses, "poses").items()}
    if diagnostics is None:
        records: dict[str, DiagnosticsRecord] = {}
    else:
        if isinstance(diagnostics, Mapping):
            from logs.eval_inputs import Diagnostics

            diagnostics = Diagnostics(_by_name(diagnostics, "diagnostics"))
        records = dict(diagnostics.records)
    names = set(estimates) | set(records)
    if names:  # with nothing localized, the ground truth alone places no query
        names |= set(gt_poses)
    default_intrinsics = info.mapping[0].intrinsics
    labels = bin_labels(bins)
    queries: list[QueryView] = []
    for name in sorted(names):
        record = records.get(name)
        where = f"diagnostics record {name!r}"
        said = record.status if record is not None else None
        final = estimates.get(name)
        uncertain = said == STATUS_UNCERTAIN
        if record is not None and final is None and (uncertain or (poses is None and said == STATUS_OK)):
            final = _pose(record.cam_from_world, f"{where}: cam_from_world")
        pnp = None
        if record is not None and record.coarse is not None:
            pnp = _pose(record.coarse.cam_from_world, f"{where}: coarse_cam_from_world")
        if final is not None and uncertain:
            status, reason = STATUS_UNCERTAIN, (record.reason if record is not None else None) or "uncertain"
        elif final is not None:
            status, reason = STATUS_OK, None
        elif record is not None and said != STATUS_OK:
            status, reason = STATUS_FAILED, str(record.reason or said or "no pose")
        elif poses is not None:
            status, reason = STATUS_MISSING, "not in the pose file"
        else:
            status = STATUS_MISSING
            reason = "no pose in its diagnostics record" if record is not None else "no record"
        gt = gt_poses.get(name)
        frame = known.get(name)
        q = QueryView(
            name=name,
            status=status,
            reason=reason,
            cam_from_world=final,
            pnp_cam_from_world=pnp,
            gt_cam_from_world=gt,
            intrinsics=frame.intrinsics if frame is not None else default_intrinsics,
            image_path=frame.image_path if frame is not None else None,
            color=NO_GT_COLOR,
            category="no ground truth" if gt_poses else "query (final pose)",
            record=record.to_dict() if record is not None else {},
        )
        if final is not None and gt is not None:
            q.t_err, q.r_err = pose_errors(final, gt)
            q.category, q.color = _classify(q.t_err, q.r_err, bins)
        if pnp is not None and gt is not None:
            q.pnp_t_err, q.pnp_r_err = pose_errors(pnp, gt)
        if final is not None and pnp is not None:
            q.moved_t = float(np.linalg.norm(camera_center(final) - camera_center(pnp)))
            q.moved_r = math.degrees(rotation_angle(final[:3, :3] @ pnp[:3, :3].T))
        queries.append(q)
    if names and not any(q.image_path for q in queries):
        notes.append("no query images: give --gt DATASET --format F (or map a dataset that holds them)")

    query_frustums = [
        Frustum(q.name, "query", q.cam_from_world, q.intrinsics, q.color, q.category, q.image_path)
        for q in queries
        if q.cam_from_world is not None
    ]
    pnp_frustums = [
        Frustum(q.name, "pnp", q.pnp_cam_from_world, q.intrinsics, PNP_COLOR, "PnP pose", q.image_path)
        for q in queries
        if q.pnp_cam_from_world is not None
    ]
    moved = [q for q in queries if q.cam_from_world is not None and q.pnp_cam_from_world is not None]
    segments = np.array(
        [[camera_center(q.pnp_cam_from_world), camera_center(q.cam_from_world)] for q in moved],
        dtype=np.float64,
    ).reshape(-1, 2, 3)
    failures = [(q.name, q.reason or q.status) for q in queries if q.cam_from_world is None]

    counts: dict[str, int] = {}
    for f in query_frustums:
        counts[f.label] = counts.get(f.label, 0) + 1
    palette = dict(zip(labels, [*_bin_colors(len(bins)), WORSE_COLOR], strict=True))
    palette.update({"no ground truth": NO_GT_COLOR, "query (final pose)": NO_GT_COLOR})
    order = [*labels, "no ground truth", "query (final pose)"]
    legend = [LegendEntry(label, palette[label], counts[label]) for label in order if label in counts]
    legend.append(LegendEntry("mapping camera", MAPPING_COLOR, len(mapping)))
    if pnp_frustums:
        legend.append(LegendEntry("PnP pose (line: PnP → refined)", PNP_COLOR, len(pnp_frustums)))

    up, look_at, eye, scale = _view_geometry([v.pose() for v in info.mapping], splats.centers)
    return Scene(
        title=map.path.resolve().name,
        splats=splats,
        mapping=mapping,
        queries=queries,
        query_frustums=query_frustums,
        pnp_frustums=pnp_frustums,
        segments=segments,
        segment_names=[q.name for q in moved],
        legend=legend,
        failures=failures,
        up=up,
        look_at=look_at,
        eye=eye,
        frustum_scale=scale,
        has_ground_truth=bool(gt_poses),
        notes=notes,
    )


def query_overlay(
    gaussians: object, query: QueryView, max_width: int | None = None
) -> tuple[np.ndarray | None, list[str]]:
    """The report's overlay (query | render at the final pose, difference) of ``query`` as uint8 RGB, or
    (None, notes) when it has no image or no final pose."""
    from logs import report

    if query.image_path is None or query.cam_from_world is None:
        why = "no image" if query.image_path is None else "no final pose"
        return None, [f"no overlay for {query.name}: {why}"]
    title = query.name
    if query.t_err is not None:
        title += f": {_cm(query.t_err)}, {query.r_err:.2f} deg"
    source = report.OverlaySource(query.image_path, query.intrinsics, query.cam_from_world)
    width = report.OVERLAY_MAX_WIDTH if max_width is None else max_width
    return report.render_overlay(gaussians, source, title, max_width=width)


__all__ = [
    "DEFAULT_ERROR_BINS",
    "MAX_SPLATS",
    "SH_C0",
    "Frustum",
    "LegendEntry",
    "QueryView",
    "Scene",
    "Splats",
    "bin_labels",
    "build_scene",
    "query_overlay",
    "quats_to_rotmats",
    "splats_from_gaussians",
]
