"""Bad input through the CLI, case by case: one line on stderr naming the problem, exit status 2, no output
written, and no file of the user's touched (issue 10's cases, as a table), plus the behaviours that are not
errors: interruption, resume, incremental results, file modes.

The `world` fixture (conftest.py, `tiny_map`) is five redkitchen frames and a tiny map of them; every case
damages its own copy of whatever it needs.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tiny_map import AVAILABLE, DATA, MISSING_REASON, World

from logs import cli
from logs.errors import InputError
from logs.fileio import REGISTRY, read_text, write_text
from logs.mapping import MapConfig, load_checkpoint, run_fingerprint, save_checkpoint
from logs.poses import write_poses

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)
NOT_UTF8 = b"frame-000000\n\xff\xfe bad bytes\n"


def digest(path: Path) -> str:
    """A hash of a file or of a whole folder tree (names, modes and contents)."""
    h = hashlib.sha256()
    if path.is_file():
        h.update(path.read_bytes())
    elif path.is_dir():
        for p in sorted(path.rglob("*")):
            h.update(str(p.relative_to(path)).encode())
            h.update(oct(p.stat().st_mode).encode())
            if p.is_file():
                h.update(p.read_bytes())
    return h.hexdigest()


def refused(
    capsys, argv: list[str], message: str, untouched: list[Path] = (), absent: list[Path] = ()
) -> None:
    """``logs argv`` ends with exit 2 and one line ``logs <command>: error: ...message...``; ``untouched``
    paths keep their exact content and ``absent`` paths are not created."""
    before = {p: digest(p) for p in untouched}
    status = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.replace("\r", "\n").split("\n") if line.strip() and "%|" not in line]
    assert status == 2, (argv, status, err)
    assert len(lines) == 1 and lines[0].startswith(f"logs {argv[0]}: error: "), err
    assert message in lines[0], (message, lines[0])
    assert "Traceback" not in err
    for p in untouched:
        assert digest(p) == before[p], f"{p} was changed"
    for p in absent:
        assert not p.exists(), f"{p} was written"


# ----------------------------------------------------------------------------------------------------------
# The table: (case id, argv from the world and a fresh folder, expected message, untouched, absent)
# ----------------------------------------------------------------------------------------------------------

Case = Callable[[World, Path], tuple[list, str, list[Path], list[Path]]]
CASES: dict[str, Case] = {}


def case(name: str) -> Callable[[Case], Case]:
    def register(fn: Case) -> Case:
        CASES[name] = fn
        return fn

    return register


def _map(w: World, out: Path, *extra) -> list:
    return ["map", w.dataset, "--format", "7scenes", "--out", out, "--iterations", "10", *extra]


@case("map --out onto a folder of the user's")
def _(w, tmp):
    folder = tmp / "my-results"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    (folder / "sub").mkdir()
    (folder / "sub" / "data.bin").write_bytes(os.urandom(64))
    return _map(w, folder), "is not a map folder written by logs", [folder], [tmp / "my-results.partial"]


@case("map --out onto the dataset itself")
def _(w, tmp):
    data = w.copy(w.dataset, f"data-{tmp.name}")
    return (
        ["map", data, "--format", "7scenes", "--out", data],
        "is not a map folder written by logs",
        [data],
        [data.with_name(data.name + ".partial")],
    )


@case("map --out an existing file")
def _(w, tmp):
    (tmp / "file").write_text("mine")
    return _map(w, tmp / "file"), "exists and is not a folder", [tmp / "file"], []


@case("map --out in a folder that cannot be written")
def _(w, tmp):
    return _map(w, Path("/proc/logs-map")), "cannot write in /proc", [], []


@case("map --out in a missing folder")
def _(w, tmp):
    return _map(w, tmp / "no" / "map"), "does not exist", [], [tmp / "no"]


@case("map --iterations 0")
def _(w, tmp):
    return (
        _map(w, tmp / "m", "--iterations", "0"),
        "argument --iterations: must be an integer >= 1",
        [],
        [tmp / "m"],
    )


@case("map --sh-degree 4")
def _(w, tmp):
    return (
        _map(w, tmp / "m", "--sh-degree", "4"),
        "argument --sh-degree: invalid choice: 4",
        [],
        [tmp / "m"],
    )


@case("map --downscale 0")
def _(w, tmp):
    return (
        _map(w, tmp / "m", "--downscale", "0"),
        "argument --downscale: must be a number >= 1",
        [],
        [tmp / "m"],
    )


@case("map --train-every 0")
def _(w, tmp):
    return _map(w, tmp / "m", "--train-every", "0"), "argument --train-every: must be an integer >= 1", [], []


@case("map --lambda-depth nan")
def _(w, tmp):
    return _map(w, tmp / "m", "--lambda-depth", "nan"), "must be a finite number", [], []


@case("map --depth that is no folder")
def _(w, tmp):
    return (
        _map(w, tmp / "m", "--depth", str(tmp / "priors")),
        "--depth must be sensor, none, mvs, sparse or a folder",
        [],
        [],
    )


@case("map --train-list that is not UTF-8")
def _(w, tmp):
    (tmp / "list.txt").write_bytes(NOT_UTF8)
    return (
        _map(w, tmp / "m", "--train-list", tmp / "list.txt"),
        "is not UTF-8 text (byte 0xff on line 2)",
        [],
        [],
    )


@case("map --train-list missing")
def _(w, tmp):
    return _map(w, tmp / "m", "--train-list", tmp / "list.txt"), "train list not found", [], []


def _damaged_dataset(w: World, tmp: Path, damage: Callable[[Path], None]) -> Path:
    data = w.copy(w.dataset, f"data-{tmp.name}")
    damage(data)
    return data


@case("map on a truncated JPEG")
def _(w, tmp):
    def cut(data):
        jpg = data / "frame-000020.color.jpg"
        jpg.write_bytes(jpg.read_bytes()[: len(jpg.read_bytes()) * 9 // 10])

    data = _damaged_dataset(w, tmp, cut)
    return (
        ["map", data, "--format", "7scenes", "--out", tmp / "m"],
        "frame-000020.color.jpg: damaged JPEG",
        [],
        [tmp / "m"],
    )


@case("map on a corrupted JPEG")
def _(w, tmp):
    def corrupt(data):
        jpg = data / "frame-000040.color.jpg"
        raw = bytearray(jpg.read_bytes())
        raw[len(raw) // 2 : len(raw) // 2 + 200] = b"\x55" * 200
        jpg.write_bytes(bytes(raw))

    data = _damaged_dataset(w, tmp, corrupt)
    return (
        ["map", data, "--format", "7scenes", "--out", tmp / "m"],
        "frame-000040.color.jpg: damaged JPEG",
        [],
        [tmp / "m"],
    )


def _depth_case(w: World, tmp: Path, image: np.ndarray, suffix: str = ".png") -> tuple:
    import cv2

    def replace(data):
        ok, encoded = cv2.imencode(suffix, image)
        (data / "frame-000000.depth.png").write_bytes(encoded.tobytes())

    data = _damaged_dataset(w, tmp, replace)
    return ["map", data, "--format", "7scenes", "--out", tmp / "m"]


@case("map on an 8-bit depth image")
def _(w, tmp):
    argv = _depth_case(w, tmp, np.full((480, 640), 100, np.uint8))
    return argv, "frame-000000.depth.png: depth is uint8 (8-bit)", [], [tmp / "m"]


@case("map on a 3-channel depth image")
def _(w, tmp):
    argv = _depth_case(w, tmp, np.full((480, 640, 3), 1000, np.uint16))
    return argv, "depth must be a 2-D single-channel image", [], [tmp / "m"]


@case("map on a JPEG saved as .depth.png")
def _(w, tmp):
    argv = _depth_case(w, tmp, np.full((480, 640), 100, np.uint8), ".jpg")
    return argv, "depth is a JPEG", [], [tmp / "m"]


@case("map on a pose file that is not UTF-8")
def _(w, tmp):
    data = _damaged_dataset(w, tmp, lambda d: (d / "frame-000020.pose.txt").write_bytes(b"1 0 0 0\n\xe9\n"))
    return (
        ["map", data, "--format", "7scenes", "--out", tmp / "m"],
        "frame-000020.pose.txt: the pose file is not UTF-8",
        [],
        [],
    )


@case("map on a COLMAP model with a zero quaternion")
def _(w, tmp):
    import cv2

    root = tmp / "colmap"
    (root / "sparse").mkdir(parents=True)
    (root / "images").mkdir()
    cv2.imwrite(str(root / "images" / "a.png"), np.zeros((48, 64, 3), np.uint8))
    (root / "sparse" / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    (root / "sparse" / "images.txt").write_text("1 0 0 0 0 0 0 0 1 a.png\n\n")
    (root / "sparse" / "points3D.txt").write_text("")
    return (
        ["map", root, "--format", "colmap", "--out", tmp / "m"],
        "images.txt:1: the rotation quaternion",
        [],
        [],
    )


def _localize(w: World, out: Path, *extra, map_dir: Path | None = None) -> list:
    return [
        "localize",
        map_dir or w.map_dir,
        "--dataset",
        w.dataset,
        "--format",
        "7scenes",
        "--out",
        out,
        *extra,
    ]


@case("localize --out and --diagnostics the same file")
def _(w, tmp):
    out = tmp / "x.json"
    return _localize(w, out, "--diagnostics", out), "--out and --diagnostics are the same file", [], [out]


@case("localize --limit -1")
def _(w, tmp):
    return (
        _localize(w, tmp / "p.txt", "--limit", "-1"),
        "argument --limit: must be an integer >= 1",
        [],
        [tmp / "p.txt"],
    )


@case("localize --limit 0")
def _(w, tmp):
    return _localize(w, tmp / "p.txt", "--limit", "0"), "argument --limit: must be an integer >= 1", [], []


@case("localize --downscale 0.5")
def _(w, tmp):
    return (
        _localize(w, tmp / "p.txt", "--downscale", "0.5"),
        "argument --downscale: must be a number >= 1",
        [],
        [],
    )


@case("localize --query-list that is not UTF-8")
def _(w, tmp):
    (tmp / "q.txt").write_bytes(NOT_UTF8)
    return (
        _localize(w, tmp / "p.txt", "--query-list", tmp / "q.txt"),
        "is not UTF-8 text",
        [],
        [tmp / "p.txt"],
    )


@case("localize --out inside the map")
def _(w, tmp):
    return _localize(w, w.map_dir / "p.txt"), "is inside the map", [w.map_dir], []


@case("localize --out onto a file of the user's")
def _(w, tmp):
    mine = tmp / "results.txt"
    mine.write_text("my own notes\n")
    return _localize(w, mine), "exists and was not written by logs", [mine], []


@case("localize --out onto a logs file edited since")
def _(w, tmp):
    out = tmp / "p.txt"
    write_text(out, "written by logs\n")
    out.write_text("edited by the user\n")
    return _localize(w, out), "exists and was not written by logs (or was changed since)", [out], []


@case("localize --diagnostics onto a file of the user's")
def _(w, tmp):
    mine = tmp / "d.json"
    mine.write_text("{}")
    return _localize(w, tmp / "p.txt", "--diagnostics", mine), "--diagnostics", [mine], [tmp / "p.txt"]


@case("localize --out that is a folder")
def _(w, tmp):
    (tmp / "folder").mkdir()
    return _localize(w, tmp / "folder"), "is a folder, expected a file name", [tmp / "folder"], []


@case("localize --out in a missing folder")
def _(w, tmp):
    return _localize(w, tmp / "no" / "p.txt"), "does not exist", [], [tmp / "no"]


@case("localize --out in a read-only place")
def _(w, tmp):
    return _localize(w, Path("/proc/p.txt")), "cannot write in /proc", [], []


def _damaged_map(w: World, tmp: Path, damage: Callable[[Path], None]) -> Path:
    copy = w.copy(w.map_dir, f"map-{tmp.name}")
    damage(copy)
    return copy


@case("localize with a damaged features.npz")
def _(w, tmp):
    m = _damaged_map(w, tmp, lambda m: (m / "features.npz").write_bytes(b"PK\x03\x04 not a zip"))
    return _localize(w, tmp / "p.txt", map_dir=m), "features.npz: damaged feature file", [], [tmp / "p.txt"]


@case("localize --depth with a damaged depth_grid.npz")
def _(w, tmp):
    m = _damaged_map(w, tmp, lambda m: (m / "depth_grid.npz").write_bytes(b"PK\x03\x04 not a zip"))
    return (
        _localize(w, tmp / "p.txt", "--depth", map_dir=m),
        "depth_grid.npz: damaged depth grid",
        [],
        [tmp / "p.txt"],
    )


@case("localize --no-depth-icp without --depth")
def _(w, tmp):
    return (
        _localize(w, tmp / "p.txt", "--no-depth-icp"),
        "--no-depth-icp is an option of --depth",
        [],
        [tmp / "p.txt"],
    )


@case("localize with a features.npz missing an array")
def _(w, tmp):
    def damage(m):
        with np.load(m / "features.npz") as data:
            arrays = {k: data[k] for k in data.files if k != "descriptors"}
        with open(m / "features.npz", "wb") as f:
            np.savez(f, **arrays)

    m = _damaged_map(w, tmp, damage)
    return _localize(w, tmp / "p.txt", map_dir=m), "damaged feature file (no array 'descriptors')", [], []


@case("localize with a damaged retrieval.npz")
def _(w, tmp):
    def damage(m):
        with np.load(m / "retrieval.npz") as data:
            arrays = {k: data[k] for k in data.files}
        arrays["vectors"] = arrays["vectors"][:, :10]
        with open(m / "retrieval.npz", "wb") as f:
            np.savez(f, **arrays)

    m = _damaged_map(w, tmp, damage)
    return _localize(w, tmp / "p.txt", map_dir=m), "retrieval.npz: damaged retrieval index", [], []


@case("localize with a map.json that is not an object")
def _(w, tmp):
    m = _damaged_map(w, tmp, lambda m: (m / "map.json").write_text("[1, 2, 3]"))
    return _localize(w, tmp / "p.txt", map_dir=m), "map.json must be a JSON object, got list", [], []


@case("localize with a non-numeric training.downscale")
def _(w, tmp):
    def damage(m):
        data = json.loads((m / "map.json").read_text())
        data["training"]["downscale"] = "eight"
        (m / "map.json").write_text(json.dumps(data))

    m = _damaged_map(w, tmp, damage)
    return (
        _localize(w, tmp / "p.txt", map_dir=m),
        "training.downscale must be a finite number, got 'eight'",
        [],
        [],
    )


@case("localize with a map.json that is not JSON")
def _(w, tmp):
    m = _damaged_map(w, tmp, lambda m: (m / "map.json").write_text('{"version": 1,'))
    return _localize(w, tmp / "p.txt", map_dir=m), "map.json:1: the map.json is not valid JSON", [], []


@case("localize with a map.json that is not UTF-8")
def _(w, tmp):
    m = _damaged_map(w, tmp, lambda m: (m / "map.json").write_bytes(b'{"version": "\xff"}'))
    return _localize(w, tmp / "p.txt", map_dir=m), "the map.json is not UTF-8", [], []


@case("localize with a map missing its Gaussians")
def _(w, tmp):
    m = _damaged_map(w, tmp, lambda m: (m / "gaussians.ply").unlink())
    return _localize(w, tmp / "p.txt", map_dir=m), "the map is incomplete, missing gaussians.ply", [], []


@case("localize with an ASCII PLY row with a number too many")
def _(w, tmp):
    def damage(m):
        header = "ply\nformat ascii 1.0\nelement vertex 2\n" + "".join(
            f"property float {p}\n"
            for p in ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
            + ["scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
        )
        rows = "0 0 1 0 0 0 0 -3 -3 -3 1 0 0 0 0.5\n0 0 2 0 0 0 0 -3 -3 -3 1 0 0 0\n"
        (m / "gaussians.ply").write_text(header + "end_header\n" + rows)

    m = _damaged_map(w, tmp, damage)
    return (
        _localize(w, tmp / "p.txt", map_dir=m),
        "vertex 0 (line 19): more values than the header's properties",
        [],
        [],
    )


@case("localize a folder holding a damaged JPEG")
def _(w, tmp):
    images = tmp / "queries"
    images.mkdir()
    raw = (DATA / "frame-000010.color.jpg").read_bytes()
    (images / "q.jpg").write_bytes(raw[: len(raw) // 2])
    argv = [
        "localize",
        w.map_dir,
        "--images",
        images,
        "--intrinsics",
        "525 525 320 240",
        "--out",
        tmp / "p.txt",
    ]
    return argv, "q.jpg: damaged JPEG", [], [tmp / "p.txt"]


@case("localize --intrinsics with a zero focal length")
def _(w, tmp):
    argv = [
        "localize",
        w.map_dir,
        "--images",
        w.dataset,
        "--intrinsics",
        "0 525 320 240",
        "--out",
        tmp / "p.txt",
    ]
    return argv, "focal lengths must be positive", [], []


@case("localize --resume without --diagnostics")
def _(w, tmp):
    return _localize(w, tmp / "p.txt", "--resume"), "--resume needs --diagnostics", [], [tmp / "p.txt"]


@case("localize --resume from another run's settings")
def _(w, tmp):
    diag = tmp / "d.json"
    write_text(
        diag, json.dumps({"format": "logs-localize-diagnostics", "settings": {"other": 1}, "queries": []})
    )
    argv = _localize(w, tmp / "p.txt", "--diagnostics", diag, "--resume")
    return argv, "was made with another map or other settings", [diag], [tmp / "p.txt"]


def _render(w: World, out: Path, *extra) -> list:
    return ["render", w.map_dir, "--out", out, *extra]


@case("render --size 16384x16384")
def _(w, tmp):
    argv = _render(
        w,
        tmp / "r.png",
        "--pose",
        "1 0 0 0 0 0 0",
        "--intrinsics",
        "500 500 8192 8192",
        "--size",
        "16384x16384",
    )
    return argv, "GiB of memory", [], [tmp / "r.png"]


@case("render --pose-file that is not UTF-8")
def _(w, tmp):
    (tmp / "p.txt").write_bytes(NOT_UTF8)
    return _render(w, tmp / "r.png", "--pose-file", tmp / "p.txt", "--name", "x"), "is not UTF-8", [], []


@case("render --out onto a PNG of the user's")
def _(w, tmp):
    mine = tmp / "photo.png"
    mine.write_bytes(b"\x89PNG\r\n\x1a\n not really")
    return _render(w, mine, "--view", "frame-000000"), "exists and was not written by logs", [mine], []


@case("render --min-occupancy 2")
def _(w, tmp):
    return (
        _render(w, tmp / "r.png", "--view", "frame-000000", "--min-occupancy", "2"),
        "must be in [0, 1]",
        [],
        [],
    )


def _eval(w: World, *extra) -> list:
    return ["eval", w.poses, "--gt", w.dataset, "--format", "7scenes", *extra]


@case("eval a pose file that is not UTF-8")
def _(w, tmp):
    (tmp / "p.txt").write_bytes(NOT_UTF8)
    return (
        ["eval", tmp / "p.txt", "--gt", w.dataset, "--format", "7scenes"],
        "the pose file is not UTF-8",
        [],
        [],
    )


@case("eval --json and --csv the same file")
def _(w, tmp):
    return (
        _eval(w, "--json", tmp / "m", "--csv", tmp / "m"),
        "--csv and --json are the same file",
        [],
        [tmp / "m"],
    )


@case("eval --json onto the pose file")
def _(w, tmp):
    return _eval(w, "--json", w.poses), "is the pose file", [w.poses], []


@case("eval --report onto a folder of the user's")
def _(w, tmp):
    folder = tmp / "site"
    folder.mkdir()
    (folder / "index.html").write_text("<p>my page</p>")
    return _eval(w, "--report", folder), "is not a report folder written by logs", [folder], []


@case("eval --diagnostics that is not JSON")
def _(w, tmp):
    (tmp / "d.json").write_text("[{")
    return (
        _eval(w, "--diagnostics", tmp / "d.json"),
        "d.json:1: the diagnostics file is not valid JSON",
        [],
        [],
    )


@case("eval --gt pose file with a zero quaternion")
def _(w, tmp):
    (tmp / "gt.txt").write_text("frame-000010 0 0 0 0 1 2 3\n")
    return ["eval", w.poses, "--gt", tmp / "gt.txt"], "gt.txt:1: zero quaternion", [], []


@case("demo --mapping-images 1")
def _(w, tmp):
    return (
        ["demo", "--out", tmp / "d", "--mapping-images", "1"],
        "must be an integer from 2 to 40",
        [],
        [tmp / "d"],
    )


@case("demo --iterations 0")
def _(w, tmp):
    return (
        ["demo", "--out", tmp / "d", "--iterations", "0"],
        "argument --iterations: must be an integer >= 1",
        [],
        [],
    )


@case("demo --out onto a folder of the user's")
def _(w, tmp):
    (tmp / "d").mkdir()
    (tmp / "d" / "mine.txt").write_text("mine")
    return ["demo", "--out", tmp / "d"], "is not a demo folder written by logs", [tmp / "d"], []


@case("an unknown option")
def _(w, tmp):
    return (
        ["localize", w.map_dir, "--out", tmp / "p.txt", "--images", tmp, "--bogus"],
        "unrecognized arguments: --bogus",
        [],
        [],
    )


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_exit_2_and_nothing_written(world, tmp_path, capsys, name):
    argv, message, untouched, absent = CASES[name](world, tmp_path)
    refused(capsys, argv, message, untouched, absent)


# ----------------------------------------------------------------------------------------------------------
# Not errors: what a careful user expects around them
# ----------------------------------------------------------------------------------------------------------


def test_map_replaces_only_a_map_it_wrote_and_keeps_the_old_one_until_the_new_is_complete(
    world, tmp_path, capsys
):
    out = world.copy(world.map_dir, f"m-{tmp_path.name}")
    (out / "map.json").write_text((out / "map.json").read_text())  # still a map written by logs map
    assert (
        cli.main(
            [
                "map",
                str(world.dataset),
                "--format",
                "7scenes",
                "--out",
                str(out),
                "--iterations",
                "5",
                "--downscale",
                "8",
            ]
        )
        == 0
    )
    assert json.loads((out / "map.json").read_text())["training"]["iterations"] == 5
    assert not out.with_name(out.name + ".partial").exists()
    assert not list(out.parent.glob(f".{out.name}.old-*")), "the replaced map is removed"


def test_map_resume_refuses_other_settings_and_a_checkpoint_past_the_iterations(world, tmp_path):
    from logs.datasets import load_dataset, select_split
    from logs.mapdir import Map

    config = MapConfig(iterations=40, downscale=8, pseudo_views_per_pair=0)
    mapping, _ = select_split(load_dataset(world.dataset, "7scenes"))
    fingerprint = run_fingerprint(world.dataset, "7scenes", {}, mapping, config)
    out = Map.output(tmp_path / "m")
    checkpoint = out.open() / "checkpoint"
    checkpoint.mkdir()
    gaussians = Map.load(world.map_dir).gaussians
    save_checkpoint(checkpoint, gaussians, 30, fingerprint)
    assert load_checkpoint(checkpoint, fingerprint, 40)[0] == 30
    with pytest.raises(InputError, match="past --iterations 20"):
        load_checkpoint(checkpoint, fingerprint, 20)
    other = run_fingerprint(world.dataset, "7scenes", {}, mapping, MapConfig(iterations=40, downscale=4))
    with pytest.raises(InputError, match="downscale: checkpoint 8, now 4"):
        load_checkpoint(checkpoint, other, 40)
    with pytest.raises(InputError, match="mapping_images"):
        load_checkpoint(checkpoint, run_fingerprint(world.dataset, "7scenes", {}, mapping[:2], config), 40)
    # Through the CLI: one line, exit 2, the checkpoint left as it was.
    before = digest(out.partial)
    argv = [
        "map",
        world.dataset,
        "--format",
        "7scenes",
        "--out",
        tmp_path / "m",
        "--resume",
        "--downscale",
        "4",
    ]
    assert cli.main([str(a) for a in argv]) == 2
    assert digest(out.partial) == before


def test_localize_writes_each_result_as_it_finishes_and_resume_skips_the_done_queries(
    world, tmp_path, monkeypatch, capsys
):
    import logs.localize as localize

    out, diag = tmp_path / "p.txt", tmp_path / "d.json"
    argv = [str(a) for a in _localize(world, out, "--diagnostics", diag, "--no-refine")]
    real = localize.Localizer.localize_frame
    seen: list[str] = []

    def dies_on_the_second(self, frame):
        if seen:
            raise KeyboardInterrupt
        seen.append(frame.name)
        return real(self, frame)

    monkeypatch.setattr(localize.Localizer, "localize_frame", dies_on_the_second)
    assert cli.main(argv) == 130
    assert "logs localize: interrupted" in capsys.readouterr().err
    records = json.loads(diag.read_text())["queries"]
    assert [r["name"] for r in records] == ["frame-000010"], "the finished query is kept"
    assert set(read_text(out).split()[:1]) <= {"frame-000010"}
    monkeypatch.setattr(
        localize.Localizer, "localize_frame", lambda self, frame: seen.append(frame.name) or real(self, frame)
    )
    assert cli.main([*argv, "--resume"]) == 0
    assert seen == ["frame-000010", "frame-000030"], "the resumed run does only the query left"
    records = json.loads(diag.read_text())["queries"]
    assert [r["name"] for r in records] == ["frame-000010", "frame-000030"]


def test_outputs_get_the_mode_of_the_umask(world, tmp_path):
    old = os.umask(0o022)
    try:
        write_poses(tmp_path / "p.txt", {"a": np.eye(4)})
        assert (tmp_path / "p.txt").stat().st_mode & 0o777 == 0o644
        os.umask(0o077)
        write_poses(tmp_path / "q.txt", {"a": np.eye(4)})
        assert (tmp_path / "q.txt").stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(old)
    umask = os.umask(0)
    os.umask(umask)
    modes = {p.name: p.stat().st_mode & 0o777 for p in world.map_dir.iterdir() if p.is_file()}
    assert set(modes.values()) == {0o666 & ~umask}, modes  # the map was built under this process's umask


def test_a_second_run_replaces_its_own_outputs(world, tmp_path, capsys):
    out = tmp_path / "r.png"
    for _ in range(2):
        assert cli.main(["render", str(world.map_dir), "--view", "frame-000000", "--out", str(out)]) == 0
    assert (tmp_path / REGISTRY).is_file()


@pytest.mark.parametrize(
    ("signum", "status", "word"), [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")]
)
def test_a_signal_ends_with_one_line_and_its_status(world, tmp_path, signum, status, word):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    argv = [
        sys.executable,
        "-m",
        "logs",
        "map",
        str(world.dataset),
        "--format",
        "7scenes",
        "--out",
        str(tmp_path / "m"),
        "--iterations",
        "100000",
        "--downscale",
        "8",
    ]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / "m.partial" / "checkpoint").exists():
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    text = err.decode(errors="replace")
    lines = [line for line in text.replace("\r", "\n").split("\n") if line.strip() and "%|" not in line]
    assert proc.returncode == status, text
    assert lines[-1] == f"logs map: {word}", text
    assert "Traceback" not in text and "***" not in text, text


def test_a_checkpoint_keeps_the_views_exposures_and_refuses_damaged_ones(world, tmp_path):
    from logs.datasets import load_dataset, select_split
    from logs.mapdir import Map

    config = MapConfig(iterations=40, downscale=8, pseudo_views_per_pair=0, exposure_lr=1e-3)
    mapping, _ = select_split(load_dataset(world.dataset, "7scenes"))
    fingerprint = run_fingerprint(world.dataset, "7scenes", {}, mapping, config)
    checkpoint = tmp_path / "checkpoint"
    checkpoint.mkdir()
    exposures = [(0.01 * k, -0.002 * k) for k in range(len(mapping))]
    save_checkpoint(checkpoint, Map.load(world.map_dir).gaussians, 30, fingerprint, exposures)
    iteration, _, loaded = load_checkpoint(checkpoint, fingerprint, 40)
    assert iteration == 30 and loaded == exposures
    state = json.loads((checkpoint / "state.json").read_text())
    state["exposures"] = [[0.1]]
    (checkpoint / "state.json").write_text(json.dumps(state))
    with pytest.raises(InputError, match="damaged exposures"):
        load_checkpoint(checkpoint, fingerprint, 40)
