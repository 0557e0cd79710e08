"""`logs view`: the command line of the 3D view, and the ``view.json`` a report reopens it from."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from logs.errors import InputError
from logs.fileio import check_distinct, check_output_file, directory_kind, read_json, write_text
from logs.options import int_in, positive_int

VIEW_JSON = "view.json"  # in a report folder: the inputs `logs view REPORT_DIR` reopens
VIEW_FORMAT = "logs-view"
VIEW_VERSION = 1
INSTALL_HINT = "pip install '.[view]' (from the logs source tree) or pip install 'viser>=1.0'"


@dataclass
class ViewInputs:
    """The paths a view is built from (what ``view.json`` records)."""

    map: Path
    poses: Path | None = None
    diagnostics: Path | None = None
    gt: Path | None = None
    gt_format: str | None = None
    query_list: Path | None = None

    def to_json(self) -> str:
        def path(p: Path | None) -> str | None:
            return None if p is None else str(Path(p).resolve())

        data = {
            "format": VIEW_FORMAT,
            "version": VIEW_VERSION,
            "map": path(self.map),
            "poses": path(self.poses),
            "diagnostics": path(self.diagnostics),
            "gt": path(self.gt),
            "gt_format": self.gt_format,
            "query_list": path(self.query_list),
        }
        return json.dumps(data, indent=2) + "\n"


def view_spec(args: argparse.Namespace) -> dict[str, str]:
    """``{"view.json": text}`` for `logs eval --report DIR --map MAP_DIR` (``{}`` without ``--map``): the
    inputs of the evaluation as absolute paths, so `logs view DIR` reopens the same scene."""
    if getattr(args, "map", None) is None:
        return {}
    inputs = ViewInputs(
        map=Path(args.map),
        poses=args.poses,
        diagnostics=args.diagnostics,
        gt=args.gt,
        gt_format=args.dataset_format,
        query_list=args.query_list,
    )
    return {VIEW_JSON: inputs.to_json()}


def read_view_json(folder: Path) -> ViewInputs:
    """The inputs recorded in ``folder/view.json``; a missing or malformed file is an `InputError`."""
    path = folder / VIEW_JSON
    if not path.is_file():
        raise InputError(
            f"{folder} is a report folder without {VIEW_JSON}: it was written without --map "
            "(rerun logs eval --report DIR --map MAP_DIR), or give MAP_DIR with --poses/--diagnostics/--gt"
        )
    data = read_json(path, VIEW_JSON)
    if not isinstance(data, dict) or data.get("format") != VIEW_FORMAT:
        raise InputError(f"{path}: not a logs view file (expected format {VIEW_FORMAT!r})")
    if data.get("version") != VIEW_VERSION:
        raise InputError(f"{path}: view file version {data.get('version')!r}, this logs reads {VIEW_VERSION}")
    values: dict[str, Path | str | None] = {}
    for key in ("map", "poses", "diagnostics", "gt", "gt_format", "query_list"):
        value = data.get(key)
        if value is not None and not isinstance(value, str):
            raise InputError(f"{path}: field {key!r} must be a string or null")
        values[key] = value if key == "gt_format" or value is None else Path(value)
    if values["map"] is None:
        raise InputError(f"{path}: names no map")
    return ViewInputs(**values)  # type: ignore[arg-type]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument(
        "path",
        type=Path,
        metavar="MAP_DIR|REPORT_DIR",
        help="a map directory, or a report folder written by logs eval --report DIR --map MAP_DIR",
    )
    parser.add_argument("--poses", type=Path, metavar="POSES.txt", help="final poses (logs localize --out)")
    parser.add_argument(
        "--diagnostics", type=Path, metavar="DIAG.json", help="PnP poses and failures (logs localize)"
    )
    parser.add_argument(
        "--gt",
        type=Path,
        metavar="PATH",
        help="ground truth: a pose file, or a dataset directory with --format",
    )
    parser.add_argument(
        "--format", dest="dataset_format", metavar="F", help="dataset format of a --gt folder"
    )
    parser.add_argument("--query-list", type=Path, metavar="FILE", help="restrict the ground truth (as eval)")
    parser.add_argument(
        "--max-splats",
        type=positive_int,
        metavar="N",
        help="show at most N Gaussians (a random subset above; default 300000)",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: every interface)")
    parser.add_argument(
        "--port",
        type=int_in(0, 65535),
        default=8080,
        metavar="P",
        help="port (8080; the next free one if taken)",
    )
    parser.add_argument(
        "--export",
        type=Path,
        metavar="FILE.html",
        help="write viser's static page of the 3D scene (no GUI) instead of serving",
    )


def resolve_inputs(args: argparse.Namespace) -> ViewInputs:
    """The map and localization inputs from the arguments (a report folder's ``view.json`` or the options)."""
    path = Path(args.path)
    if not path.exists():
        raise FileNotFoundError(f"map or report not found: {path}")
    given = [
        flag
        for flag, v in (
            ("--poses", args.poses),
            ("--diagnostics", args.diagnostics),
            ("--gt", args.gt),
            ("--query-list", args.query_list),
        )
        if v is not None
    ]
    if path.is_dir() and (directory_kind(path) == "report" or (path / VIEW_JSON).is_file()):
        if given or args.dataset_format is not None:
            raise InputError(
                f"{path} is a report folder: it names its own inputs (view.json); drop {', '.join(given) or '--format'}"
            )
        return read_view_json(path)
    if args.dataset_format is not None and args.gt is None:
        raise InputError("--format is the format of a --gt dataset folder; give --gt")
    if args.query_list is not None and args.gt is None:
        raise InputError("--query-list restricts the ground truth; give --gt")
    if args.gt is not None and args.poses is None and args.diagnostics is None:
        raise InputError(
            "--gt colours localized queries by their error: give --poses and/or --diagnostics too"
        )
    return ViewInputs(path, args.poses, args.diagnostics, args.gt, args.dataset_format, args.query_list)


def require_viser() -> None:
    """`InputError` with the install command when viser (>= 1.0) cannot be imported."""
    try:
        import viser
    except ImportError:
        raise InputError(f"the 3D view needs viser, which is not installed: {INSTALL_HINT}") from None
    major = str(getattr(viser, "__version__", "0")).split(".")[0]
    if not major.isdigit() or int(major) < 1:
        raise InputError(f"the 3D view needs viser >= 1.0, found {viser.__version__}: {INSTALL_HINT}")


def load_scene(inputs: ViewInputs, max_splats: int | None = None) -> tuple[object, object]:
    """(Scene, Map) of the inputs: every file is read and checked here (bad input raises `InputError`)."""
    from logs.eval_inputs import ground_truth_options, load_diagnostics, load_ground_truth
    from logs.mapdir import Map
    from logs.poses import read_poses
    from logs.view.scene import MAX_SPLATS, build_scene

    map_ = Map.load(inputs.map).require("gaussians")
    poses = None
    if inputs.poses is not None:
        if not Path(inputs.poses).is_file():
            raise FileNotFoundError(f"pose file not found: {inputs.poses}")
        poses = read_poses(inputs.poses)
    diagnostics = load_diagnostics(inputs.diagnostics) if inputs.diagnostics is not None else None
    gt = None
    if inputs.gt is not None:
        if inputs.query_list is not None and not Path(inputs.query_list).is_file():
            raise FileNotFoundError(f"query list not found: {inputs.query_list}")
        options = ground_truth_options(map_.info, inputs.gt, inputs.gt_format)
        gt = load_ground_truth(inputs.gt, inputs.gt_format, inputs.query_list, dataset_options=options)
    scene = build_scene(
        map_, poses, diagnostics, gt, max_splats=MAX_SPLATS if max_splats is None else max_splats
    )
    return scene, map_


def run(args: argparse.Namespace) -> int:
    inputs = resolve_inputs(args)
    if args.export is not None:
        if Path(args.export).suffix.lower() not in (".html", ".htm"):
            raise InputError(f"--export must be an .html file, got {args.export}")
        check_distinct(
            {"--export": args.export},
            inputs={"pose file": inputs.poses, "--diagnostics": inputs.diagnostics, "--gt": inputs.gt},
            input_dirs={"map": inputs.map},
        )
        check_output_file(args.export, "--export")
    require_viser()
    scene, map_ = load_scene(inputs, args.max_splats)
    for note in scene.notes:
        print(f"logs view: note: {note}", file=sys.stderr)
    from logs.view import server as view_server

    if args.export is not None:
        write_text(args.export, view_server.scene_html(scene))
        print(f"wrote {args.export} ({scene.splats.count:,} splats, {len(scene.query_frustums)} queries)")
        return 0

    server = view_server.start_server(args.host, args.port)
    try:
        view_server.show_scene(server, scene, map_.gaussians)
        port = server.get_port()
        host = "localhost" if args.host in ("0.0.0.0", "::") else args.host
        moved = f" (port {args.port} was taken)" if args.port not in (0, port) else ""
        print(
            f"logs view: serving http://{host}:{port}{moved}: {scene.splats.count:,} splats, "
            f"{len(scene.mapping)} mapping views, {len(scene.query_frustums)} of {len(scene.queries)} queries "
            "placed; Ctrl-C stops",
            flush=True,
        )
        while True:
            time.sleep(3600.0)
    finally:
        view_server.stop_server(server)
