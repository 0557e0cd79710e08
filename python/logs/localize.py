"""`logs localize`: a map + query images → a pose file and per-query diagnostics.

Per query (METHOD.md §2): coarse pose by retrieval, covisibility clustering, SIFT matching and PnP-RANSAC
(`logs.coarse`); then photometric refinement against the Gaussian map in the Rust core (`adam`, the paper's
optimiser, or `gauss-newton`, Levenberg–Marquardt with analytic per-pixel Jacobians), at the map's training
resolution unless `--downscale` says otherwise. A query the coarse stage cannot localize is reported as
`failed` with its reason and gets no pose line: there is never a fallback pose. The refiner keeps the PnP pose
when refinement does not lower the photometric cost (`accepted: false`). Every pose gets a confidence
(`logs.confidence`: PnP support, agreement with a second PnP opinion and with refinement, photometric fit of
the map rendered at it); below ``--min-confidence`` the query is `uncertain`: its pose is in the diagnostics
but not in the pose file (unless ``--keep-uncertain``). The refined pose is then expressed in
the frame of the mapping poses around it (`logs.alignment`; `--no-align` keeps the map's own frame); the
diagnostics keep both and name the mapping views used. With ``--depth`` on a map made with sensor depth, the
query's depth is then aligned by ICP to the mapping views' depth (`logs.depth_icp`; ``--no-depth-icp`` skips
it), which corrects what the map gets wrong between its views; the diagnostics say whether it was applied.

Outputs: the pose file (`name qw qx qy qz tx ty tz`, cam_from_world, sorted by name) and the diagnostics, a
JSON object (`logs.diagnostics`, the schema `logs eval` reads too: the map, the settings, and a ``queries``
list of per-query records: status, reason, retrieved images, inliers, coarse and final pose, costs, iterations,
covariance, time per stage). Both are rewritten atomically as queries finish (`ResultWriter`): after a query
whenever the time since the last rewrite is at least `WRITE_EVERY_COST` times what that rewrite took (after
almost every query on a batch of 50; a rewrite of 1000 queries' diagnostics takes 0.7 s), and at the end, also of
an interrupted batch (Ctrl-C, SIGTERM). So they are valid at every moment and an interrupted batch keeps what
it finished (a killed process loses at most the queries since the last rewrite); ``--resume`` (with ``--diagnostics``)
skips the queries already recorded, after checking that the map and settings are the ones they were made with.
Every query image is read and checked before the first query runs.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from logs import _core, distributed
from logs.alignment import Anchors
from logs.coarse import CoarseConfig, CoarseLocalizer, CoarseResult
from logs.confidence import DEFAULT_MIN_CONFIDENCE, Evidence, confidence, gather_evidence, photometric_fit
from logs.datasets import load_dataset, select_split
from logs.datasets._common import image_size, list_images
from logs.datasets.base import Frame, Intrinsics
from logs.datasets.images import (
    IMAGE_SUFFIXES,
    decode_image,
    downscale_depth,
    load_color,
    load_frame_depth,
    strip_image_suffix,
)
from logs.datasets.split import read_name_list
from logs.depth_icp import GridViews, grid_views, refine_with_depth
from logs.diagnostics import FORMAT as DIAGNOSTICS_FORMAT
from logs.diagnostics import CoarseRecord, DiagnosticsRecord, read_diagnostics, write_diagnostics
from logs.errors import InputError
from logs.features import read_grey, single_threaded_blas
from logs.fileio import check_distinct, check_output_file, read_bytes
from logs.geometry import camera_of
from logs.mapdir import DEPTH_GRID, MAP_JSON, Map, MapInfo
from logs.options import float_at_least, fraction, positive_int
from logs.poses import write_poses
from logs.status import STATUS_FAILED, STATUS_OK, STATUS_UNCERTAIN

REFINERS = ("gauss-newton", "adam")


@dataclass
class LocalizeConfig:
    refine: bool = True
    refiner: str = "gauss-newton"
    use_depth: bool = False  # geometric residual with the query's sensor depth (RGB-D)
    # With use_depth: after photometric refinement, ICP of the query's depth against the mapping views' sensor
    # depth (logs.depth_icp), on maps that have it
    depth_icp: bool = True
    align: bool = True  # express refined poses in the frame of the nearby mapping poses (logs.alignment)
    downscale: float | None = None  # refinement resolution; None = the map's training downscale
    coarse: CoarseConfig = field(default_factory=CoarseConfig)
    # The refinement settings (typed: a misspelt setting fails here); None: `refiner`'s preset. Their optimizer
    # must be `refiner`.
    refine_options: _core.RefineOptions | None = None
    # A pose below this confidence (logs.confidence) is `uncertain`: diagnostics only, unless --keep-uncertain.
    min_confidence: float = DEFAULT_MIN_CONFIDENCE


@dataclass
class QueryResult:
    name: str
    status: str  # "ok" | "uncertain" (a pose, but not trusted: confidence below the threshold) | "failed"
    reason: str | None
    cam_from_world: np.ndarray | None
    coarse: CoarseResult | None
    refinement: dict | None
    timings: dict[str, float]
    evidence: Evidence | None = None
    confidence: float | None = None  # logs.confidence.confidence of the evidence

    def record(self) -> DiagnosticsRecord:
        """The query's diagnostics record (`logs.diagnostics`)."""
        coarse = None
        if self.coarse is not None:
            # A CoarseRecord keeps these fields of the CoarseResult, by the same names.
            coarse = CoarseRecord(**{f.name: getattr(self.coarse, f.name) for f in fields(CoarseRecord)})
        refinement = None
        if self.refinement is not None:
            refinement = {
                k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.refinement.items()
            }
        return DiagnosticsRecord(
            name=self.name,
            status=self.status,
            reason=self.reason,
            confidence=self.confidence,
            cam_from_world=self.cam_from_world,
            timings=self.timings,
            coarse=coarse,
            evidence=None if self.evidence is None else self.evidence.to_dict(),
            refinement=refinement,
        )


def _glibc_malloc_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL(None).malloc_trim  # type: ignore[no-any-return]
    except (AttributeError, OSError):  # not glibc (musl, macOS, Windows): nothing to call
        return None


_MALLOC_TRIM = _glibc_malloc_trim()


def return_freed_memory() -> None:
    """Give the memory freed by a query back to the system (glibc's ``malloc_trim``; elsewhere nothing).

    A query frees what it allocated (the renders, the Jacobians, SIFT's scale space), but glibc keeps freed
    blocks of its worker threads' arenas mapped: without this a batch's resident memory grew by about 2.5 MB
    per query (redkitchen, 50-frame map: 558 MB peak over 50 queries, 360 MB with it, and no slower). Called
    after each query and between its coarse stage and its refinement.
    """
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


class Localizer:
    """Localizes query images against one map directory (loads it once)."""

    def __init__(self, map_dir: Path | Map, config: LocalizeConfig | None = None) -> None:
        self.map = map_dir if isinstance(map_dir, Map) else Map.load(map_dir)
        self.map_dir = self.map.path
        self.config = config or LocalizeConfig()
        if self.config.refiner not in REFINERS:
            raise InputError(f"unknown refiner {self.config.refiner!r}; choose one of {', '.join(REFINERS)}")
        if not 0.0 <= self.config.min_confidence <= 1.0:
            raise InputError(f"the confidence threshold must be in [0, 1], got {self.config.min_confidence}")
        options = self.config.refine_options
        if options is not None and options.optimizer.value != self.config.refiner:
            raise InputError(
                f"refine_options are for {options.optimizer.value!r}, the refiner is {self.config.refiner!r}"
            )
        if self.config.downscale is not None and not self.config.downscale >= 1.0:
            raise InputError(f"the refinement downscale must be >= 1, got {self.config.downscale}")
        self.map.require("sparse", "features", "retrieval", "gaussians")
        self.info: MapInfo = self.map.info
        self.coarse = CoarseLocalizer.from_map(self.map, self.config.coarse)
        self.gaussians = self.map.gaussians  # refinement, and the photometric check of every pose
        self.downscale = float(
            self.info.downscale if self.config.downscale is None else self.config.downscale
        )
        views = self.info.mapping
        self.anchors = None  # only what refinement with alignment needs (poses checked by `Map.load`)
        use_anchors = self.config.refine and self.config.align
        if use_anchors and all(v.map_cam_from_world is not None for v in views):
            self.anchors = Anchors(
                [v.name for v in views], [v.pose() for v in views], [v.map_cam_from_world for v in views]
            )
        self.depth_views: GridViews | None = None  # what the query's depth is aligned to (ICP)
        if self.config.refine and self.config.use_depth and self.config.depth_icp:
            grid = self.map.depth_grid()
            if grid is not None:
                self.depth_views = grid_views(grid, {v.name: (v.pose(), v.intrinsics) for v in views})

    def settings(self) -> dict:
        """What a result depends on besides the query: the map (its path and map.json) and the settings."""
        map_json = read_bytes(self.map_dir / MAP_JSON, MAP_JSON)
        return json.loads(
            json.dumps(
                {
                    "map": str(self.map_dir.resolve()),
                    "map_json_sha256": hashlib.sha256(map_json).hexdigest(),
                    "config": asdict(self.config),
                    "downscale": self.downscale,
                },
                default=lambda o: o.as_dict(),  # typed core options (LocalizeConfig.refine_options)
            )
        )

    def localize_frame(self, frame: Frame) -> QueryResult:
        """Coarse pose, then refinement, of one query frame (its own pose, if any, is not used)."""
        try:
            # numpy's BLAS on one thread for the whole query, not only its matching: OpenBLAS's worker threads
            # otherwise spun after a two-thread product of the coarse stage, on the cores the refinement runs on
            # (15.9 % of the CPU samples of `logs localize --depth` on redkitchen-50, under 3 % with this).
            with single_threaded_blas():
                return self._localize_frame(frame)
        finally:
            return_freed_memory()

    def _localize_frame(self, frame: Frame) -> QueryResult:
        start = time.perf_counter()
        coarse = self.coarse.localize(read_grey(frame.image_path), frame.intrinsics)
        timings = {f"coarse_{k}": v for k, v in coarse.timings.items()}
        if not coarse.ok:
            timings["total"] = time.perf_counter() - start
            return QueryResult(
                frame.name, STATUS_FAILED, coarse.reason, None, coarse, None, timings, confidence=0.0
            )
        pose, refinement = coarse.cam_from_world, None
        map_frame_pose = pose
        # The coarse stage's freed buffers go back before refinement allocates its own: otherwise glibc keeps
        # both, and the batch's peak is their sum (redkitchen, 50-frame map: 286-291 MiB against 271-277).
        return_freed_memory()
        color, intrinsics = load_color(frame, self.downscale)
        if self.config.refine:
            t0 = time.perf_counter()
            refinement = self.refine(frame, coarse, query=(color, intrinsics))
            timings["refine"] = time.perf_counter() - t0
            pose = np.asarray(refinement["cam_from_world"], dtype=np.float64)
            map_frame_pose = np.asarray(refinement["map_frame_cam_from_world"], dtype=np.float64)
        t0 = time.perf_counter()
        fit = photometric_fit(self.gaussians, camera_of(intrinsics), color, map_frame_pose)
        timings["check"] = time.perf_counter() - t0
        evidence = gather_evidence(
            coarse, map_frame_pose, refinement, fit, frame.intrinsics.width, frame.intrinsics.height
        )
        score = confidence(evidence)
        status, reason = STATUS_OK, None
        if score < self.config.min_confidence:
            status, reason = STATUS_UNCERTAIN, f"confidence {score:.3f} < {self.config.min_confidence:g}"
        timings["total"] = time.perf_counter() - start
        return QueryResult(frame.name, status, reason, pose, coarse, refinement, timings, evidence, score)

    def refine(
        self, frame: Frame, coarse: CoarseResult, query: tuple[np.ndarray, Intrinsics] | None = None
    ) -> dict:
        """The core's refinement result from the coarse pose, with `cam_from_world` aligned to the mapping
        poses (`map_frame_cam_from_world`: the refined pose in the map's frame; `alignment`: what was
        done). ``query``: the frame's colour image at the refinement resolution and its intrinsics, when the
        caller has loaded them already."""
        color, intrinsics = query if query is not None else load_color(frame, self.downscale)
        depth = full_depth = None
        if self.config.use_depth:
            if frame.depth_path is None:
                raise InputError(f"{frame.name}: --depth needs query depth, the dataset has none for it")
            full_depth = load_frame_depth(frame)  # read once: the ICP uses it whole, refinement downscaled
            depth = downscale_depth(full_depth, self.downscale)
        keypoints = np.asarray(coarse.inlier_keypoints, dtype=np.float32) / self.downscale
        options = self.config.refine_options or _core.RefineOptions(optimizer=self.config.refiner)
        result = _core.refine_pose(
            self.gaussians,
            camera_of(intrinsics),
            color,
            coarse.cam_from_world,
            query_depth=depth,
            keypoints=keypoints,
            options=options,
        )
        out = result.as_dict()
        refined = np.asarray(out["cam_from_world"], dtype=np.float64)
        out["map_frame_cam_from_world"] = refined
        if not out["accepted"]:  # the refiner kept the PnP pose, which is in the given frame already
            out["alignment"] = {
                "applied": False,
                "reason": "refinement rejected: the PnP pose is kept as it is",
            }
        elif not self.config.align:
            out["alignment"] = {"applied": False, "reason": "disabled (--no-align)"}
        elif self.anchors is None:
            out["alignment"] = {
                "applied": False,
                "reason": "the map has no map-optimal mapping poses (rebuild it)",
            }
        else:
            aligned, info = self.anchors.align_pose(refined)
            out["cam_from_world"] = aligned
            out["alignment"] = {"applied": True} | asdict(info)
        if full_depth is not None:
            out["depth_icp"] = self._depth_icp(frame, full_depth, out)
        return out

    def _depth_icp(self, frame: Frame, depth: np.ndarray, out: dict) -> dict:
        """ICP of the query's depth from the refined (aligned) pose, which it replaces when applied; the
        record of what was done."""
        if not self.config.depth_icp:
            return {"applied": False, "reason": "disabled (--no-depth-icp)"}
        if self.depth_views is None:
            return {
                "applied": False,
                "reason": f"the map has no {DEPTH_GRID} (made without sensor depth, or before it existed)",
            }
        t0 = time.perf_counter()
        result = refine_with_depth(
            self.depth_views, depth, frame.intrinsics, np.asarray(out["cam_from_world"], dtype=np.float64)
        )
        if result.applied:
            out["cam_from_world"] = result.cam_from_world
        return result.record() | {"seconds": time.perf_counter() - t0}


def query_frames_from_dataset(path: Path, fmt: str, query_list: Path | None, info: MapInfo) -> list[Frame]:
    dataset = (
        load_dataset(path, fmt, **info.dataset_options)
        if fmt == info.dataset_format
        else load_dataset(path, fmt)
    )
    if query_list is not None:
        names = {strip_image_suffix(n) for _, n in read_name_list(query_list)}
        by_name = dataset.by_name()
        unknown = sorted(names - set(by_name))
        if unknown:
            raise InputError(f"{query_list}: {len(unknown)} names are not in the dataset, e.g. {unknown[:3]}")
        return [by_name[n] for n in sorted(names)]
    mapped = {v.name for v in info.mapping}
    _, queries = select_split(dataset)
    queries = [f for f in queries if f.name not in mapped]
    if not queries:  # the map used a custom split: the queries are what it did not map
        queries = [f for f in dataset.frames if f.name not in mapped]
    return queries


def query_frames_from_images(folder: Path, intrinsics_text: str) -> list[Frame]:
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: image folder not found")
    try:
        fx, fy, cx, cy = (float(v) for v in intrinsics_text.split())
    except ValueError as err:
        raise InputError(f'--intrinsics must be "fx fy cx cy", got {intrinsics_text!r}') from err
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise InputError(
            f"--intrinsics: focal lengths must be positive and every value finite, got {intrinsics_text!r}"
        )
    frames = []
    for path in list_images(folder):
        w, h = image_size(path)
        frames.append(Frame(path.stem, path, Intrinsics(fx, fy, cx, cy, w, h), np.eye(4)))
    if not frames:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return frames


def check_query_inputs(frames: Sequence[Frame], use_depth: bool) -> None:
    """Decode every query image (and depth, with ``use_depth``) once before the first query runs, so a damaged
    file stops the batch before any work, naming the file."""
    for frame in tqdm(frames, desc="check queries", unit="img", leave=False):
        image = decode_image(frame.image_path, "grey")
        if image.shape != (frame.intrinsics.height, frame.intrinsics.width):
            raise InputError(
                f"{frame.image_path}: image is {image.shape[1]}x{image.shape[0]} but its intrinsics say "
                f"{frame.intrinsics.width}x{frame.intrinsics.height}"
            )
        if use_depth:
            if frame.depth_path is None:
                raise InputError(f"{frame.name}: --depth needs query depth, the dataset has none for it")
            load_frame_depth(frame)


# Both files are rewritten whole, so a rewrite costs more as the batch grows (measured: 0.06 s with 50
# queries' diagnostics, 0.7 s with 1000, 2.7 s with 5000). After every query that would be quadratic in the
# batch; a rewrite waits until this many times its cost has passed since the last, so rewriting takes at most
# about a tenth of the time.
WRITE_EVERY_COST = 10.0


class ResultWriter:
    """The pose file and diagnostics of one batch, rewritten atomically as results arrive (valid at every
    moment), with the records of an earlier run of the same batch when resuming. `add` rewrites them when
    `WRITE_EVERY_COST` times the last rewrite's time has passed since it; `flush` writes what `add` left."""

    def __init__(
        self,
        out: Path,
        diagnostics: Path | None,
        settings: dict,
        names: Sequence[str],
        *,
        resume: bool = False,
        keep_uncertain: bool = False,
    ) -> None:
        self.out, self.diagnostics, self.settings = Path(out), diagnostics, settings
        # The statuses whose poses go into the pose file (an uncertain pose only when asked for).
        self.written = {STATUS_OK, STATUS_UNCERTAIN} if keep_uncertain else {STATUS_OK}
        self.order = {name: i for i, name in enumerate(names)}
        self.records: dict[str, DiagnosticsRecord] = {}
        self.write_every_cost = WRITE_EVERY_COST
        self._pending = False  # records added since the last rewrite
        self._written_at = -float("inf")  # time.perf_counter() at the end of the last rewrite
        self._write_seconds = 0.0  # what it took
        if resume:
            if diagnostics is None:
                raise InputError("--resume needs --diagnostics: the record of which queries are done")
            if diagnostics.exists():
                self.records = self._earlier_records(diagnostics)

    def _earlier_records(self, path: Path) -> dict[str, DiagnosticsRecord]:
        earlier = read_diagnostics(path)
        if earlier.format != DIAGNOSTICS_FORMAT:
            raise InputError(f"{path}: not the diagnostics of a logs localize run; cannot resume from it")
        if earlier.settings != self.settings:
            before = earlier.settings or {}
            keys = sorted(
                k for k in set(self.settings) | set(before) if before.get(k) != self.settings.get(k)
            )
            raise InputError(
                f"--resume: {path} was made with another map or other settings (differs in: {', '.join(keys)}); "
                "run without --resume to start over"
            )
        done = {r.name: r for r in earlier.records}
        foreign = sorted(set(done) - set(self.order))
        if foreign:
            raise InputError(
                f"--resume: {path} holds {len(foreign)} queries that this run does not localize (e.g. "
                f"{foreign[0]!r}); resume with the same queries"
            )
        return done

    def done(self, name: str) -> bool:
        return name in self.records

    def add(self, result: QueryResult) -> None:
        self.records[result.name] = result.record()
        self._pending = True
        if time.perf_counter() - self._written_at >= self.write_every_cost * self._write_seconds:
            self.write()

    def flush(self) -> None:
        """Rewrite the files if a result was added since they were last written."""
        if self._pending:
            self.write()

    def write(self) -> None:
        start = time.perf_counter()
        poses = {
            name: r.cam_from_world
            for name, r in self.records.items()
            if r.status in self.written and r.cam_from_world is not None
        }
        write_poses(self.out, poses)
        if self.diagnostics is not None:
            write_diagnostics(self.diagnostics, self.settings, self.sorted_records())
        self._pending = False
        self._written_at = time.perf_counter()
        self._write_seconds = self._written_at - start

    def sorted_records(self) -> list[DiagnosticsRecord]:
        return sorted(self.records.values(), key=lambda r: self.order.get(r.name, len(self.order)))


def localize_all(
    localizer: Localizer, frames: list[Frame], writer: ResultWriter | None = None
) -> list[QueryResult]:
    """Localize ``frames`` in order; with a ``writer``, each result is handed to it as soon as it is known
    (and written by the end, also when interrupted), and the queries it already holds are skipped."""
    results = []
    todo = [f for f in frames if writer is None or not writer.done(f.name)]
    counts = {STATUS_UNCERTAIN: 0, STATUS_FAILED: 0}
    try:
        with tqdm(
            todo, desc="localize", unit="query", initial=len(frames) - len(todo), total=len(frames)
        ) as bar:
            for frame in bar:
                result = localizer.localize_frame(frame)
                results.append(result)
                if result.status in counts:
                    counts[result.status] += 1
                if writer is not None:
                    writer.add(result)
                bar.set_postfix(counts)
    finally:
        if writer is not None:
            writer.flush()
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map_dir", type=Path, help="a map directory written by `logs map`")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--dataset", type=Path, help="dataset root (queries: its test split or unmapped images)"
    )
    source.add_argument("--images", type=Path, help="a folder of query images (needs --intrinsics)")
    parser.add_argument("--format", help="dataset format (with --dataset)")
    parser.add_argument("--query-list", type=Path, help="file with one query name per line (with --dataset)")
    parser.add_argument("--intrinsics", help='"fx fy cx cy" of the query images (with --images)')
    parser.add_argument("--out", type=Path, required=True, help="pose file to write")
    parser.add_argument("--diagnostics", type=Path, help="per-query JSON to write")
    parser.add_argument("--no-refine", action="store_true", help="PnP poses only")
    parser.add_argument("--refiner", choices=REFINERS, default="gauss-newton")
    parser.add_argument("--depth", action="store_true", help="use the queries' sensor depth in refinement")
    parser.add_argument(
        "--no-depth-icp",
        action="store_true",
        help="with --depth: skip aligning the query's depth to the mapping views' depth after refinement",
    )
    parser.add_argument(
        "--no-align",
        action="store_true",
        help="report refined poses in the map's own frame, not aligned to the nearby mapping poses",
    )
    parser.add_argument(
        "--downscale", type=float_at_least(1.0), help="refinement resolution (default: the map's)"
    )
    parser.add_argument(
        "--min-confidence",
        type=fraction,
        default=DEFAULT_MIN_CONFIDENCE,
        metavar="C",
        help=f"a pose with a lower confidence is `uncertain` (default {DEFAULT_MIN_CONFIDENCE:g})",
    )
    parser.add_argument(
        "--keep-uncertain",
        action="store_true",
        help="write uncertain poses to the pose file too (they are always in the diagnostics)",
    )
    parser.add_argument("--limit", type=positive_int, help="localize only the first N queries")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted batch: skip the queries already in --diagnostics (same map and settings)",
    )
    distributed.add_localize_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.ray is not None:
        distributed.require_ray()  # before any work: without Ray installed, one line and status 2
    check_distinct(
        {"--out": args.out, "--diagnostics": args.diagnostics},
        inputs={"query list": args.query_list},
        input_dirs={"map": args.map_dir},
    )
    if args.no_depth_icp and not args.depth:
        raise InputError("--no-depth-icp is an option of --depth (which uses the queries' sensor depth)")
    check_output_file(args.out, "--out")
    if args.diagnostics is not None:
        check_output_file(args.diagnostics, "--diagnostics")
    config = LocalizeConfig(
        refine=not args.no_refine,
        refiner=args.refiner,
        use_depth=args.depth,
        depth_icp=not args.no_depth_icp,
        align=not args.no_align,
        downscale=args.downscale,
        min_confidence=args.min_confidence,
    )
    localizer = Localizer(args.map_dir, config)
    if args.dataset is not None:
        if not args.format:
            raise InputError("--dataset needs --format")
        frames = query_frames_from_dataset(args.dataset, args.format, args.query_list, localizer.info)
    else:
        if not args.intrinsics:
            raise InputError("--images needs --intrinsics")
        frames = query_frames_from_images(args.images, args.intrinsics)
    if args.limit is not None:
        frames = frames[: args.limit]
    check_query_inputs(frames, config.use_depth)
    writer = ResultWriter(
        args.out,
        args.diagnostics,
        localizer.settings(),
        [f.name for f in frames],
        resume=args.resume,
        keep_uncertain=args.keep_uncertain,
    )
    skipped = sum(writer.done(f.name) for f in frames)
    if skipped:
        print(f"resuming: {skipped} of {len(frames)} queries are done already")
    writer.write()  # the outputs exist (and are valid) from the start
    if args.ray is not None:  # the same queries, config and writer, on Ray actors (logs.distributed)
        distributed.localize_with_args(args, localizer, frames, writer)
    else:
        localize_all(localizer, frames, writer)
    records = writer.sorted_records()
    others = [r for r in records if r.status != STATUS_OK]
    uncertain = sum(r.status == STATUS_UNCERTAIN for r in others)
    kept = " (in the pose file: --keep-uncertain)" if args.keep_uncertain else " (diagnostics only)"
    print(
        f"{len(records) - len(others)} of {len(records)} queries localized, {uncertain} uncertain"
        f"{kept if uncertain else ''}, {len(others) - uncertain} failed; poses written to {args.out}"
    )
    for r in others:
        print(f"  {r.status}: {r.name} ({r.reason})")
    return 0
