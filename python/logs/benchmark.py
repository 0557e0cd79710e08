"""`logs benchmark`: map, localize and evaluate the scenes and splits of one spec file, and write one table.

The way to reproduce a table of results (e.g. every scene of 7-Scenes and Cambridge Landmarks): each row of
the spec is one scene with its split; the command maps it (`logs.mapping.build_map`), localizes its queries
(`logs.localize`, the queries `logs localize --dataset` would take), evaluates them against the dataset's
ground truth (`logs.eval_results.evaluate_poses`, PnP and refined, as `logs eval` does) and adds its row to
the table. Without ``--ray`` the scenes run one after the other here; with ``--ray [ADDRESS]`` each scene is
one Ray task (`logs.distributed.run_tasks`) with its own CPUs (the spec's ``cpus``, else its share of the
cluster: cluster CPUs / scenes, at most one node's), in which mapping and localization run as on one machine.
The datasets must be at the same path on every node; the rows, pose files and diagnostics come back to this
machine and are written here, the maps are written by the tasks under ``--out`` (shared storage keeps them
in one place).

Spec (TOML, or JSON with the same structure; relative paths are relative to the spec file)::

    [defaults]                       # optional: keys every scene gets unless it sets them
    format = "7scenes"
    map = { iterations = 3000 }

    [[scene]]
    name = "redkitchen-10"           # unique: the row's name and the file names under --out
    dataset = "../shared/data/7scenes-redkitchen"
    format = "7scenes"               # a `logs map --format`
    split = { train_count = 10 }     # train_count | train_every | train_list (default: the dataset's split)
    map = { preset = "default", downscale = 2, depth = "sensor" }  # preset and `MapConfig` fields
    localize = { refiner = "gauss-newton", limit = 20 }  # refine, refiner, use_depth, align, downscale,
                                     # limit (the first N queries), query_list, min_confidence
    dataset_options = {}             # reader options (e.g. intrinsics = [525, 525, 320, 240])
    nerf_units = false               # translation errors in NeRF units (LLFF)
    cpus = 2                         # with --ray: this scene's CPUs

    [evaluation]
    recalls = ["2cm_2deg", "5cm_5deg"]   # keys of logs.evaluate.RECALL_THRESHOLDS shown in the table

Outputs in ``--out DIR`` (a folder of its own, marked as a benchmark output): ``results.md``, ``results.csv``
and ``results.json`` (one row per scene, in spec order, rewritten after every scene), and per scene
``maps/NAME/``, ``poses/NAME.txt``, ``diagnostics/NAME.json`` and ``scenes/NAME.json`` (its row).
``--resume`` keeps the rows already in ``scenes/`` whose spec entry is unchanged and runs the others. A scene
that fails (e.g. too few SfM points) gets an error row; the others still run, and the command exits with 1.
``--maps-only`` maps the scenes and stops: many-scene mapping, one Ray task per scene with ``--ray``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import sys
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from logs import distributed
from logs.datasets import FORMATS, load_dataset, select_split
from logs.diagnostics import DiagnosticsRecord, write_diagnostics
from logs.errors import InputError, LogsError
from logs.eval_inputs import Diagnostics
from logs.eval_results import evaluate_poses
from logs.evaluate import RECALL_THRESHOLDS
from logs.fileio import OutputDir, read_json, read_text, write_json, write_text
from logs.geometry import pose_from_qt, pose_to_qt
from logs.localize import (
    REFINERS,
    LocalizeConfig,
    Localizer,
    check_query_inputs,
    localize_all,
    query_frames_from_dataset,
)
from logs.mapdir import Map
from logs.mapping import DEPTH_SOURCES, FORMAT_PRESETS, PRESETS, MapConfig, build_map
from logs.poses import write_poses
from logs.status import STATUS_FAILED, STATUS_OK, STATUS_UNCERTAIN
from logs.tables import Table

KIND = "benchmark"
FORMAT = "logs-benchmark"
VERSION = 1
SCENE_KEYS = {
    "name",
    "dataset",
    "format",
    "split",
    "map",
    "localize",
    "dataset_options",
    "nerf_units",
    "cpus",
}
SPLIT_KEYS = {"train_count": int, "train_every": int, "train_list": Path}
LOCALIZE_KEYS = {
    "refine": bool,
    "refiner": str,
    "use_depth": bool,
    "align": bool,
    "downscale": float,
    "limit": int,
    "query_list": Path,
    "min_confidence": float,
}
DEFAULT_RECALLS = ("2cm_2deg", "5cm_5deg")


# ----------------------------------------------------------------------------------------------------------
# The spec
# ----------------------------------------------------------------------------------------------------------


@dataclass
class Scene:
    """One row of the benchmark: a dataset, its split, the map and localization settings."""

    name: str
    dataset: Path
    format: str
    split: dict  # select_split keywords
    map_config: MapConfig
    localize_config: LocalizeConfig
    limit: int | None = None
    query_list: Path | None = None
    dataset_options: dict = field(default_factory=dict)
    nerf_units: bool = False
    cpus: int | None = None
    entry: dict = field(default_factory=dict)  # the spec entry, paths resolved (what --resume compares)
    mapped: dict | None = None  # --resume: the map row of a map this entry made already (reused as it is)


@dataclass
class Spec:
    path: Path
    scenes: list[Scene]
    recalls: list[str]


def _load_document(path: Path) -> dict:
    if path.suffix.lower() == ".json":
        data = read_json(path, "benchmark spec")
    else:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            raise InputError(f"{path}: reading TOML needs Python 3.11; write the spec as JSON") from None
        try:
            data = tomllib.loads(read_text(path, "benchmark spec"))
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"{path}: not valid TOML ({err})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: the spec must be a table / object")
    return data


def _check_type(value: object, kind: type, where: str) -> object:
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
        str: isinstance(value, str),
        Path: isinstance(value, str) and bool(value),
        dict: isinstance(value, dict),
    }.get(kind, isinstance(value, kind))
    if not ok:
        name = {Path: "a path", float: "a finite number"}.get(kind, kind.__name__)
        raise InputError(f"{where} must be {name}, got {value!r}")
    return float(value) if kind is float else value


def _merge(defaults: dict, entry: dict) -> dict:
    """``entry`` over ``defaults``; the map / localize / dataset_options tables merge key by key, the split
    table is replaced as a whole."""
    out = dict(defaults)
    for key, value in entry.items():
        if key in ("map", "localize", "dataset_options") and isinstance(value, dict):
            out[key] = {**defaults.get(key, {}), **value}
        else:
            out[key] = value
    return out


def load_spec(path: Path) -> Spec:
    """The spec at ``path``, every entry checked (`InputError` naming the file, the scene and the key)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"benchmark spec not found: {path}")
    data = _load_document(path)
    unknown = set(data) - {"defaults", "scene", "evaluation"}
    if unknown:
        raise InputError(
            f"{path}: unknown top-level key(s) {sorted(unknown)}; expected defaults, scene, evaluation"
        )
    defaults = _check_type(data.get("defaults", {}), dict, f"{path}: defaults")
    entries = data.get("scene")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{path}: no [[scene]] entries")
    base_dir = path.parent
    map_types = {f.name: type(f.default) for f in dataclasses.fields(MapConfig) if f.name != "train"}
    map_types |= {"preset": str, "train": dict}

    def resolve(text: str) -> Path:
        p = Path(text).expanduser()
        return p if p.is_absolute() else (base_dir / p).resolve()

    scenes: list[Scene] = []
    for i, raw in enumerate(entries):
        where = f"{path}: scene {i + 1}"
        _check_type(raw, dict, where)
        entry = _merge(defaults, raw)
        name = _check_type(entry.get("name"), str, f"{where}: name")
        where = f"{path}: scene {name!r}"
        if (
            not name
            or any(c in name for c in "/\\")
            or name.startswith(".")
            or any(c.isspace() for c in name)
        ):
            raise InputError(f"{where}: a name must be a plain file name (no slash, space or leading dot)")
        bad = set(entry) - SCENE_KEYS
        if bad:
            raise InputError(f"{where}: unknown key(s) {sorted(bad)}; expected {sorted(SCENE_KEYS)}")
        for key in ("dataset", "format"):
            if key not in entry:
                raise InputError(f"{where}: missing {key!r}")
        dataset = resolve(_check_type(entry["dataset"], Path, f"{where}: dataset"))
        fmt = _check_type(entry["format"], str, f"{where}: format").lower()
        if fmt not in FORMATS:
            raise InputError(f"{where}: unknown format {fmt!r}; one of {', '.join(FORMATS)}")
        split: dict = {}
        for key, value in _check_type(entry.get("split", {}), dict, f"{where}: split").items():
            if key not in SPLIT_KEYS:
                raise InputError(f"{where}: unknown split key {key!r}; one of {', '.join(SPLIT_KEYS)}")
            value = _check_type(value, SPLIT_KEYS[key], f"{where}: split.{key}")
            split[key] = resolve(value) if SPLIT_KEYS[key] is Path else value
        if len(split) > 1:
            raise InputError(f"{where}: the split takes one of {', '.join(SPLIT_KEYS)}")
        map_settings = dict(_check_type(entry.get("map", {}), dict, f"{where}: map"))
        for key, value in map_settings.items():
            if key not in map_types:
                raise InputError(
                    f"{where}: unknown map setting {key!r}; one of {', '.join(sorted(map_types))}"
                )
            map_settings[key] = _check_type(value, map_types[key], f"{where}: map.{key}")
        preset = map_settings.pop("preset", None)
        if preset is not None and preset not in PRESETS:
            raise InputError(f"{where}: map.preset must be one of {', '.join(PRESETS)}, got {preset!r}")
        base = PRESETS[preset] if preset else FORMAT_PRESETS.get(fmt, PRESETS["default"])
        if map_settings.get("depth", base.depth) not in DEPTH_SOURCES:
            map_settings["depth"] = str(resolve(map_settings.get("depth", base.depth)))
        map_config = dataclasses.replace(base, **map_settings)
        try:
            map_config.check()
        except InputError as err:
            raise InputError(f"{where}: {err}") from None
        loc = dict(_check_type(entry.get("localize", {}), dict, f"{where}: localize"))
        for key, value in loc.items():
            if key not in LOCALIZE_KEYS:
                raise InputError(
                    f"{where}: unknown localize setting {key!r}; one of {', '.join(LOCALIZE_KEYS)}"
                )
            loc[key] = _check_type(value, LOCALIZE_KEYS[key], f"{where}: localize.{key}")
        limit = loc.pop("limit", None)
        query_list = resolve(loc.pop("query_list")) if "query_list" in loc else None
        if limit is not None and limit < 1:
            raise InputError(f"{where}: localize.limit must be >= 1, got {limit}")
        if loc.get("refiner", "gauss-newton") not in REFINERS:
            raise InputError(f"{where}: localize.refiner must be one of {', '.join(REFINERS)}")
        if "downscale" in loc and not loc["downscale"] >= 1.0:
            raise InputError(f"{where}: localize.downscale must be >= 1")
        cpus = entry.get("cpus")
        if cpus is not None and (_check_type(cpus, int, f"{where}: cpus") < 1):
            raise InputError(f"{where}: cpus must be >= 1")
        normalized = json.loads(json.dumps(entry, default=str))
        normalized["dataset"] = str(dataset)
        normalized["map_config"] = json.loads(json.dumps(dataclasses.asdict(map_config)))
        scenes.append(
            Scene(
                name=name,
                dataset=dataset,
                format=fmt,
                split=split,
                map_config=map_config,
                localize_config=LocalizeConfig(**loc),
                limit=limit,
                query_list=query_list,
                dataset_options=dict(
                    _check_type(entry.get("dataset_options", {}), dict, f"{where}: dataset_options")
                ),
                nerf_units=bool(_check_type(entry.get("nerf_units", False), bool, f"{where}: nerf_units")),
                cpus=cpus,
                entry=normalized,
            )
        )
    names = [s.name for s in scenes]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"{path}: scene names must be unique; {', '.join(twice)} appear more than once")
    evaluation = _check_type(data.get("evaluation", {}), dict, f"{path}: evaluation")
    bad = set(evaluation) - {"recalls"}
    if bad:
        raise InputError(f"{path}: unknown evaluation key(s) {sorted(bad)}; expected recalls")
    recalls = evaluation.get("recalls", list(DEFAULT_RECALLS))
    known = [key for key, _, _ in RECALL_THRESHOLDS]
    if not isinstance(recalls, list) or not all(isinstance(r, str) and r in known for r in recalls):
        raise InputError(f"{path}: evaluation.recalls must list keys among {', '.join(known)}")
    return Spec(path, scenes, list(recalls))


def check_inputs(scene: Scene) -> None:
    """Before any work: the dataset reads and its split gives a map (on this machine: the datasets are at the
    same path on every node), and the listed files exist."""
    where = f"scene {scene.name!r}"
    if not scene.dataset.is_dir():
        raise FileNotFoundError(f"{where}: dataset not found: {scene.dataset}")
    for what, p in (
        ("split.train_list", scene.split.get("train_list")),
        ("localize.query_list", scene.query_list),
    ):
        if p is not None and not Path(p).is_file():
            raise FileNotFoundError(f"{where}: {what} not found: {p}")
    try:
        mapping, _ = select_split(
            load_dataset(scene.dataset, scene.format, **scene.dataset_options), **scene.split
        )
    except InputError as err:
        raise InputError(f"{where}: {err}") from None
    if len(mapping) < 2:
        raise InputError(f"{where}: {len(mapping)} mapping image(s); a map needs at least 2")


# ----------------------------------------------------------------------------------------------------------
# One scene: map, localize, evaluate (in this process, or as one Ray task)
# ----------------------------------------------------------------------------------------------------------


@dataclass
class SceneOutcome:
    name: str
    row: dict  # the table row (also scenes/NAME.json)
    records: list[DiagnosticsRecord] = field(default_factory=list)  # diagnostics records, in query order
    settings: dict = field(default_factory=dict)  # the localizer's settings (diagnostics header)
    poses: dict = field(default_factory=dict)  # name -> cam_from_world of the localized queries


def run_scene(scene: Scene, out: Path, *, resume: bool = False, maps_only: bool = False) -> SceneOutcome:
    """Map ``scene`` into ``out/maps/NAME``, localize its queries and evaluate them. An error a user can cause
    (`LogsError`, `OSError`) becomes an error row instead of stopping the other scenes."""
    row: dict = {"name": scene.name, "spec": scene.entry}
    try:
        return _run_scene(scene, Path(out), row, resume, maps_only)
    except (LogsError, OSError, MemoryError) as err:
        return SceneOutcome(scene.name, row | {"error": f"{type(err).__name__}: {err}"})


def _run_scene(scene: Scene, out: Path, row: dict, resume: bool, maps_only: bool) -> SceneOutcome:
    map_dir = out / "maps" / scene.name
    if scene.mapped is not None and (map_dir / "map.json").is_file():
        Map.load(map_dir)  # a map this entry made (--resume): checked, not rebuilt
        row["map"] = scene.mapped
    else:
        started = time.perf_counter()
        info = build_map(
            scene.dataset,
            scene.format,
            map_dir,
            scene.map_config,
            split=scene.split,
            dataset_options=scene.dataset_options,
            resume=resume,
        )
        row["map"] = {
            "seconds": time.perf_counter() - started,
            "mapping_views": len(info.mapping),
            "num_gaussians": info.stats.get("num_gaussians"),
            "psnr_mapping": info.quality.get("psnr_mapping"),
            "psnr_queries_at_gt": info.quality.get("psnr_queries_at_gt"),
        }
    if maps_only:
        return SceneOutcome(scene.name, row)
    localizer = Localizer(map_dir, scene.localize_config)
    frames = query_frames_from_dataset(scene.dataset, scene.format, scene.query_list, localizer.info)
    if scene.limit is not None:
        frames = frames[: scene.limit]
    if not frames:
        raise InputError(f"scene {scene.name!r}: no queries to localize")
    check_query_inputs(frames, localizer.config.use_depth)
    started = time.perf_counter()
    results = localize_all(localizer, frames)
    seconds = time.perf_counter() - started
    records = [r.record() for r in results]
    # The poses as the pose file holds them (a quaternion and a translation), so that a row is exactly what
    # `logs eval` says of the files written here.
    # Uncertain poses are left out, as the pose file and `logs eval` (without --accept-uncertain) leave them.
    estimates = {
        r.name: None
        if r.cam_from_world is None or r.status != STATUS_OK
        else pose_from_qt(*pose_to_qt(r.cam_from_world))
        for r in results
    }
    truth = {f.name: np.asarray(f.cam_from_world, dtype=np.float64) for f in frames}
    scale = 1.0
    if scene.nerf_units:
        dataset = load_dataset(scene.dataset, scene.format, **scene.dataset_options)
        if "nerf_scale" not in dataset.extra:
            raise InputError(f"scene {scene.name!r}: nerf_units needs a dataset with a NeRF scale (LLFF)")
        scale = float(dataset.extra["nerf_scale"])
    evaluation = evaluate_poses(
        estimates, truth, diagnostics=Diagnostics({r.name: r for r in records}), scale=scale
    )
    methods = {"PnP": evaluation.results.get("PnP")}
    if localizer.config.refine:
        methods["refined"] = evaluation.result
    row["queries"] = len(frames)
    row["unit"] = "m" if scale == 1.0 else "NeRF units"
    row["metrics"] = {m: r.to_dict() for m, r in methods.items() if r is not None}
    row["localize"] = {
        "seconds": seconds,
        "median_query_s": float(np.median([r.timings["total"] for r in results])),
        "failed": sum(r.status == STATUS_FAILED for r in results),
        # below the confidence threshold: in the diagnostics, not in the pose file (as logs localize)
        "uncertain": sum(r.status == STATUS_UNCERTAIN for r in results),
    }
    poses = {
        r.name: r.cam_from_world for r in results if r.status == STATUS_OK and r.cam_from_world is not None
    }
    return SceneOutcome(scene.name, row, records, localizer.settings(), poses)


# ----------------------------------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------------------------------


def _recall_label(key: str) -> str:
    for k, t, r in RECALL_THRESHOLDS:
        if k == key:
            t_text = f"{t:g} m" if t >= 1 else f"{100 * t:g} cm"
            return f"{t_text}, {r:g}°"
    return key


def table_columns(recalls: list[str]) -> list[tuple[str, str]]:
    """(key, Markdown header) of the table's columns."""
    cols = [("scene", "scene"), ("mapping", "mapping views"), ("queries", "queries")]
    for method in ("PnP", "refined"):
        cols += [(f"{method}_t", f"{method} t"), (f"{method}_r", f"{method} r (°)")]
        cols += [(f"{method}_recall_{k}", f"{method} {_recall_label(k)} (%)") for k in recalls]
    cols += [("failed", "failed"), ("uncertain", "uncertain"), ("map_s", "map (s)"), ("query_s", "s / query")]
    return cols


def table_values(row: dict, recalls: list[str]) -> dict[str, object]:
    """The row's numbers by column key (None where there is nothing: a failed scene, no refinement)."""
    values: dict[str, object] = {"scene": row["name"]}
    values["mapping"] = row.get("map", {}).get("mapping_views")
    values["queries"] = row.get("queries")
    for method in ("PnP", "refined"):
        m = row.get("metrics", {}).get(method)
        values[f"{method}_t"] = None if m is None else m["median_translation_m"]
        values[f"{method}_r"] = None if m is None else m["median_rotation_deg"]
        for k in recalls:
            values[f"{method}_recall_{k}"] = None if m is None else m["recall"][k]
    values["failed"] = row.get("localize", {}).get("failed")
    values["uncertain"] = row.get("localize", {}).get("uncertain")
    values["map_s"] = row.get("map", {}).get("seconds")
    values["query_s"] = row.get("localize", {}).get("median_query_s")
    return values


def _cell(key: str, value: object, row: dict) -> str:
    if value is None:  # an infinite median (half the queries failed) of a method the row has, else nothing
        method = key.split("_")[0]
        return "inf" if key.endswith(("_t", "_r")) and method in row.get("metrics", {}) else "–"
    if key.endswith("_t"):
        return f"{100 * value:.2f} cm" if row.get("unit") == "m" else f"{value:.4f} u"
    if key.endswith("_r"):
        return f"{value:.2f}"
    if "_recall_" in key:
        return f"{100 * value:.1f}"
    if key == "map_s":
        return f"{value:.0f}"
    if key == "query_s":
        return f"{value:.2f}"
    return str(value)


def markdown(rows: list[dict], recalls: list[str]) -> str:
    cols = table_columns(recalls)
    cells = []
    for row in rows:
        values = table_values(row, recalls)
        cells.append([_cell(k, values[k], row) for k, _ in cols])
    errors = [f"- {r['name']}: {r['error']}" for r in rows if "error" in r]
    text = Table([h for _, h in cols], cells).markdown()
    if errors:
        text += "\nerrors:\n" + "\n".join(errors) + "\n"
    return text


def csv_text(rows: list[dict], recalls: list[str]) -> str:
    cols = [k for k, _ in table_columns(recalls)] + ["unit", "error"]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(cols)
    for row in rows:
        values = table_values(row, recalls) | {"unit": row.get("unit", ""), "error": row.get("error", "")}
        writer.writerow(["" if values[c] is None else values[c] for c in cols])
    return buffer.getvalue()


def write_tables(out: Path, spec: Spec, rows: list[dict]) -> None:
    write_text(out / "results.md", markdown(rows, spec.recalls))
    write_text(out / "results.csv", csv_text(rows, spec.recalls))
    write_json(
        out / "results.json",
        {"format": FORMAT, "version": VERSION, "spec": str(spec.path.resolve()), "rows": rows},
    )


# ----------------------------------------------------------------------------------------------------------
# The command
# ----------------------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, help="the scenes and splits: a TOML (or JSON) file")
    parser.add_argument(
        "--out", type=Path, required=True, help="output folder (new, empty, or an earlier run's)"
    )
    parser.add_argument(
        "--resume", action="store_true", help="keep the finished rows whose spec entry is unchanged"
    )
    parser.add_argument("--maps-only", action="store_true", help="map every scene, then stop")
    distributed.add_ray_option(
        parser,
        f"one Ray task per scene ({distributed.INSTALL_HINT}): no ADDRESS starts a local Ray instance, "
        "`auto` or HOST:PORT joins a running cluster",
    )


def _scene_cpus(scenes: list[Scene]) -> list[int]:
    """Each scene's CPUs: its own ``cpus``, else its share of the cluster (at most one node's CPUs)."""
    total, largest = distributed.cluster_cpus(distributed.require_ray())
    share = max(1, min(largest, total // max(1, len(scenes))))
    return [s.cpus or share for s in scenes]


def run(args: argparse.Namespace) -> int:
    if args.ray is not None:
        distributed.require_ray()
    spec = load_spec(args.spec)
    for scene in spec.scenes:
        check_inputs(scene)
    output = OutputDir(args.out, KIND)
    out = output.open_in_place()
    for folder in ("maps", "poses", "diagnostics", "scenes"):
        (out / folder).mkdir(exist_ok=True)
    rows: dict[str, dict] = {}
    if args.resume:
        for scene in spec.scenes:
            saved = out / "scenes" / f"{scene.name}.json"
            if saved.is_file():
                row = read_json(saved, "scene row")
                if isinstance(row, dict) and row.get("spec") == scene.entry and "error" not in row:
                    if args.maps_only or "metrics" in row:
                        rows[scene.name] = row
                    elif isinstance(row.get("map"), dict):  # mapped only (--maps-only): localize it now
                        scene.mapped = row["map"]
        if rows:
            print(f"resuming: {len(rows)} of {len(spec.scenes)} scenes are done already")
    todo = [s for s in spec.scenes if s.name not in rows]
    order = [s.name for s in spec.scenes]

    def finish(outcome: SceneOutcome) -> None:
        rows[outcome.name] = outcome.row
        if outcome.records:
            write_poses(out / "poses" / f"{outcome.name}.txt", outcome.poses)
            write_diagnostics(out / "diagnostics" / f"{outcome.name}.json", outcome.settings, outcome.records)
        write_json(out / "scenes" / f"{outcome.name}.json", outcome.row)
        write_tables(out, spec, [rows[n] for n in order if n in rows])
        status = f"error: {outcome.row['error']}" if "error" in outcome.row else "done"
        print(f"scene {outcome.name}: {status}", file=sys.stderr)

    work = partial(run_scene, out=out.resolve(), resume=args.resume, maps_only=args.maps_only)
    write_tables(out, spec, [rows[n] for n in order if n in rows])
    if args.ray is None:
        for scene in todo:
            finish(work(scene))
    elif todo:
        with distributed.connect(args.ray):
            cpus = _scene_cpus(todo)
            print(
                f"ray: {len(todo)} scenes as Ray tasks with {', '.join(map(str, cpus))} CPUs each",
                file=sys.stderr,
            )
            for _, outcome in distributed.run_tasks(work, todo, num_cpus=cpus, desc="scenes"):
                finish(outcome)
    final = [rows[n] for n in order]
    sys.stdout.write(markdown(final, spec.recalls))
    print(f"results written to {out / 'results.md'} (and results.csv, results.json)")
    return 1 if any("error" in r for r in final) else 0
