"""logs view: the scene model (no viser), the viser adapter, the CLI, the report's view.json, and the page
in headless Chromium.

The scene is a synthetic room with a nerfstudio dataset rendered from it: v0 and v1 map, v2..v5 are queries
(v2 exact, v3 1.5 cm off, v4 10 cm off, v5 failed). The browser test uses a map of its own: a wall of cyan
splats in front of the cameras, a colour no frustum or GUI element has.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from headless_chromium import CHROMIUM
from PIL import Image
from synthetic_scene import HEIGHT, INTRINSICS, WIDTH, make_room, view_poses, write_nerfstudio_dataset

from logs import _core, cli, report
from logs.eval_inputs import load_diagnostics, load_ground_truth
from logs.geometry import camera_center, exp_se3, quat_to_rotmat
from logs.mapdir import Map, MapInfo, MappingView
from logs.poses import read_poses, write_poses
from logs.view import build_scene, query_overlay
from logs.view import scene as view_scene
from logs.view.command import VIEW_JSON

QUERIES = [f"images/v{i}" for i in range(2, 6)]


def _has_viser() -> bool:
    try:
        import viser  # noqa: F401
    except ImportError:
        return False
    return True


needs_viser = pytest.mark.skipif(not _has_viser(), reason="viser is not installed (pip install '.[view]')")


def write_map(map_dir: Path, gaussians: _core.Gaussians, views: dict[str, np.ndarray], dataset: Path) -> Path:
    map_dir.mkdir(parents=True)
    gaussians.save(map_dir / "gaussians.ply")
    mapping = [MappingView(name, INTRINSICS, pose.tolist()) for name, pose in views.items()]
    MapInfo(str(dataset), "nerfstudio", {}, mapping, []).save(map_dir)
    return map_dir


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("view")
    room = make_room(20000)
    poses = {f"v{i}": p for i, p in enumerate(view_poses(6, seed=4))}
    dataset = write_nerfstudio_dataset(tmp / "ds", room, poses, test_names=[f"v{i}" for i in range(2, 6)])
    map_dir = write_map(tmp / "map", room, {f"images/v{i}": poses[f"v{i}"] for i in (0, 1)}, dataset)
    gt = {f"images/v{i}": poses[f"v{i}"] for i in range(6)}
    estimates = {
        "images/v2": gt["images/v2"],
        "images/v3": exp_se3(np.r_[0.015, 0.0, 0.0, 0.0, 0.0, 0.0]) @ gt["images/v3"],
        "images/v4": exp_se3(np.r_[0.0, 0.1, 0.0, 0.0, 0.0, 0.0]) @ gt["images/v4"],
    }
    pnp = {name: exp_se3(np.r_[0.03, 0.0, 0.02, 0.0, 0.01, 0.0]) @ pose for name, pose in estimates.items()}
    write_poses(tmp / "poses.txt", estimates)
    records = [
        {
            "name": name,
            "status": "ok",
            "reason": None,
            "cam_from_world": pose.tolist(),
            "coarse_cam_from_world": pnp[name].tolist(),
            "num_inliers": 40,
            "num_correspondences": 60,
        }
        for name, pose in estimates.items()
    ]
    records.append({"name": "images/v5", "status": "failed", "reason": "too few inliers (3)"})
    diag = tmp / "diag.json"
    diag.write_text(json.dumps({"format": "logs-localize-diagnostics", "queries": records}))
    return {
        "tmp": tmp,
        "room": room,
        "map": map_dir,
        "dataset": dataset,
        "poses": tmp / "poses.txt",
        "diag": diag,
        "gt": gt,
        "estimates": estimates,
        "pnp": pnp,
    }


def full_scene(world: dict, **kwargs) -> view_scene.Scene:
    return build_scene(
        Map.load(world["map"]),
        poses=read_poses(world["poses"]),
        diagnostics=load_diagnostics(world["diag"]),
        ground_truth=load_ground_truth(world["dataset"], "nerfstudio"),
        **kwargs,
    )


# ----------------------------------------------------------------------------------------------------------
# The scene model (no viser)
# ----------------------------------------------------------------------------------------------------------


def test_scene_holds_splats_frustums_and_colours_by_error(world):
    scene = full_scene(world, max_splats=5000)
    # Splats: subsampled to the cap, the map's count kept and shown.
    assert scene.splats.count == 5000 and scene.splats.total == 20000 and scene.splats.subsampled
    assert "5,000 splats of 20,000" in scene.summary_markdown()
    assert scene.splats.centers.shape == (5000, 3) and scene.splats.covariances.shape == (5000, 3, 3)
    assert scene.splats.rgbs.shape == (5000, 3) and scene.splats.opacities.shape == (5000, 1)

    # One frustum per mapping view (with its image), per placed query and per PnP pose.
    assert [f.name for f in scene.mapping] == ["images/v0", "images/v1"]
    assert all(
        f.kind == "mapping" and f.image_path is not None and f.image_path.is_file() for f in scene.mapping
    )
    assert [f.name for f in scene.query_frustums] == ["images/v2", "images/v3", "images/v4"]
    assert [f.name for f in scene.pnp_frustums] == ["images/v2", "images/v3", "images/v4"]
    for f in scene.query_frustums:
        np.testing.assert_allclose(f.cam_from_world, world["estimates"][f.name], atol=1e-9)
        assert f.image_path == world["dataset"] / f"{f.name}.png"
    assert [q.name for q in scene.queries] == QUERIES

    # Colours by error: v2 exact, v3 1.5 cm, v4 10 cm.
    colour = {f.name: f.color for f in scene.query_frustums}
    assert colour == {
        "images/v2": view_scene.BIN_COLORS[0],
        "images/v3": view_scene.BIN_COLORS[1],
        "images/v4": view_scene.WORSE_COLOR,
    }
    q3 = scene.query("images/v3")
    assert q3.t_err == pytest.approx(0.015, abs=1e-9) and q3.r_err == pytest.approx(0.0, abs=1e-6)
    assert q3.category == "< 2 cm, 2°" and q3.pnp_t_err is not None and q3.pnp_t_err > 0.015
    legend = {e.label: (e.color, e.count) for e in scene.legend}
    assert legend["< 1 cm, 1°"] == (view_scene.BIN_COLORS[0], 1)
    assert legend["< 2 cm, 2°"] == (view_scene.BIN_COLORS[1], 1)
    assert legend["≥ 5 cm or 5°"] == (view_scene.WORSE_COLOR, 1)
    assert "< 5 cm, 5°" not in legend  # no query in that bin
    assert legend["mapping camera"][1] == 2 and legend["PnP pose (line: PnP → refined)"][1] == 3

    # PnP -> refined segments join the camera centres; the movement is recorded.
    assert scene.segments.shape == (3, 2, 3) and scene.segment_names == [
        "images/v2",
        "images/v3",
        "images/v4",
    ]
    for (start, end), name in zip(scene.segments, scene.segment_names, strict=True):
        np.testing.assert_allclose(start, camera_center(world["pnp"][name]), atol=1e-9)
        np.testing.assert_allclose(end, camera_center(world["estimates"][name]), atol=1e-9)
        q = scene.query(name)
        assert q.moved_t == pytest.approx(float(np.linalg.norm(end - start)), abs=1e-9)
        assert q.moved_r == pytest.approx(math.degrees(0.01), abs=1e-6)

    # The failure is listed with its reason and has no frustum.
    assert scene.failures == [("images/v5", "too few inliers (3)")]
    assert scene.query("images/v5").status == "failed"
    assert scene.has_ground_truth and not scene.notes
    assert np.linalg.norm(scene.up) == pytest.approx(1.0) and scene.frustum_scale > 0


def test_splats_are_the_gaussians_in_viewer_form(world):
    room = world["room"]
    splats = view_scene.splats_from_gaussians(room, max_splats=None)
    assert splats.count == splats.total == len(room)
    np.testing.assert_array_equal(splats.centers, room.means)
    for k in (0, 123, 19999):
        rot = quat_to_rotmat(np.asarray(room.quats[k], dtype=np.float64))
        expected = rot @ np.diag(np.exp(2.0 * room.log_scales[k].astype(np.float64))) @ rot.T
        np.testing.assert_allclose(splats.covariances[k], expected, rtol=1e-4, atol=1e-9)
    rgb = np.clip(0.5 + view_scene.SH_C0 * room.sh[:, 0, :], 0.0, 1.0)
    np.testing.assert_allclose(splats.rgbs, rgb, atol=1e-6)
    np.testing.assert_allclose(splats.opacities[:, 0], 1.0 / (1.0 + np.exp(-room.raw_opacities)), atol=1e-6)
    # The subset is a fixed one (same map, same splats) of distinct Gaussians.
    a = view_scene.splats_from_gaussians(room, max_splats=777)
    b = view_scene.splats_from_gaussians(room, max_splats=777)
    np.testing.assert_array_equal(a.centers, b.centers)
    assert len(np.unique(a.centers, axis=0)) == 777
    with pytest.raises(ValueError, match="max_splats"):
        view_scene.splats_from_gaussians(room, max_splats=0)


def test_splats_no_mapping_camera_sees_are_left_out(world):
    view = (np.eye(4), INTRINSICS)  # looks along +z; 60 px focal length, 64 x 48 image
    points = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [5.0, 0.0, 2.0], [0.5, 0.3, 2.0]])
    assert view_scene.seen_by(points, [view]).tolist() == [True, False, False, True]
    m = Map.load(world["map"])
    keep = view_scene.seen_by(
        np.asarray(world["room"].means), [(v.pose(), v.intrinsics) for v in m.info.mapping]
    )
    assert 0 < keep.sum() < len(keep)
    scene = build_scene(m, dataset_images=False, max_splats=None)
    assert scene.splats.count == keep.sum() and scene.splats.unseen == len(keep) - keep.sum()
    assert not scene.splats.subsampled
    np.testing.assert_array_equal(scene.splats.centers, np.asarray(world["room"].means)[keep])
    assert f"{scene.splats.unseen:,} that no mapping camera sees left out" in scene.summary_markdown()
    everything = build_scene(m, dataset_images=False, max_splats=None, only_seen=False)
    assert everything.splats.count == everything.splats.total == len(keep)


def test_frustum_pose_is_camera_to_world():
    cam_from_world = exp_se3(np.array([0.3, -0.2, 0.5, 0.4, -0.3, 0.2]))
    f = view_scene.Frustum("q", "query", cam_from_world, INTRINSICS, (0, 0, 0), "q")
    wxyz, position = f.world_pose()
    world_from_cam = np.linalg.inv(cam_from_world)
    np.testing.assert_allclose(quat_to_rotmat(wxyz), world_from_cam[:3, :3], atol=1e-12)
    np.testing.assert_allclose(position, world_from_cam[:3, 3], atol=1e-12)
    # A point 1 m along the optical axis (OpenCV +z) lands 1 m in front of the centre.
    ahead = cam_from_world @ np.r_[position + quat_to_rotmat(wxyz) @ [0.0, 0.0, 1.0], 1.0]
    np.testing.assert_allclose(ahead[:3], [0.0, 0.0, 1.0], atol=1e-12)
    assert f.fov == pytest.approx(2.0 * math.atan(HEIGHT / 2.0 / INTRINSICS.fy))
    assert f.aspect == pytest.approx(WIDTH / HEIGHT)


def test_scene_without_ground_truth_or_pose_file(world):
    m = Map.load(world["map"])
    # Diagnostics alone: the ok records' poses are the final ones, one colour, no error.
    scene = build_scene(m, diagnostics=load_diagnostics(world["diag"]), max_splats=1000)
    assert [f.name for f in scene.query_frustums] == ["images/v2", "images/v3", "images/v4"]
    assert {f.color for f in scene.query_frustums} == {view_scene.NO_GT_COLOR}
    assert scene.legend[0].label == "query (final pose)" and scene.legend[0].count == 3
    assert all(q.t_err is None for q in scene.queries) and not scene.has_ground_truth
    assert scene.failures == [("images/v5", "too few inliers (3)")]
    # Poses alone: no PnP, no lines; a ground-truth query the pose file lacks is "missing".
    gt = {name: world["gt"][name] for name in QUERIES}
    scene = build_scene(m, poses=read_poses(world["poses"]), ground_truth=gt, max_splats=1000)
    assert scene.pnp_frustums == [] and scene.segments.shape == (0, 2, 3)
    assert scene.failures == [("images/v5", "not in the pose file")]
    assert [q.status for q in scene.queries] == ["ok", "ok", "ok", "missing"]
    assert len(scene.query_frustums) == 3
    # A pose file that lacks a query its diagnostics localized: missing from the pose file, not "failed".
    fewer = {n: p for n, p in read_poses(world["poses"]).items() if n != "images/v3"}
    scene = build_scene(m, poses=fewer, diagnostics=load_diagnostics(world["diag"]), max_splats=1000)
    assert scene.failures == [("images/v3", "not in the pose file"), ("images/v5", "too few inliers (3)")]
    assert scene.query("images/v3").pnp_cam_from_world is not None and len(scene.pnp_frustums) == 3
    # The map alone: splats and mapping cameras.
    scene = build_scene(m, dataset_images=False)
    assert scene.queries == [] and len(scene.mapping) == 2 and scene.mapping[0].image_path is None


def test_query_overlay_is_the_reports(world):
    scene = full_scene(world, max_splats=1000)
    image, notes = query_overlay(world["room"], scene.query("images/v2"))
    assert notes == []
    assert image.dtype == np.uint8 and image.shape == (report.OVERLAY_HEADER + HEIGHT, 2 * WIDTH + 4, 3)
    # At the exact pose the render half matches the query image (the dataset is rendered from the map).
    query = np.asarray(Image.open(world["dataset"] / "images" / "v2.png").convert("RGB"), dtype=np.float64)
    render_half = image[report.OVERLAY_HEADER + HEIGHT - 8 :, WIDTH - 16 : WIDTH - 2].astype(np.float64)
    assert np.abs(render_half - query[-8:, WIDTH - 16 : WIDTH - 2]).mean() < 3.0
    none, notes = query_overlay(world["room"], scene.query("images/v5"))
    assert none is None and "no final pose" in notes[0]


# ----------------------------------------------------------------------------------------------------------
# CLI: bad input and the missing extra
# ----------------------------------------------------------------------------------------------------------


def one_line_error(capsys, argv: list, message: str) -> None:
    status = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("logs view: error: "), err
    assert message in lines[0], (message, lines[0])


def test_view_without_viser_says_how_to_install(world, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "viser", None)  # `import viser` raises ImportError
    one_line_error(capsys, ["view", world["map"]], "pip install '.[view]'")


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing map", "map or report not found"),
        ("gt without poses", "give --poses and/or --diagnostics too"),
        ("format without gt", "--format is the format of a --gt dataset folder"),
        ("report without view.json", "report folder without view.json"),
        ("report plus options", "is a report folder: it names its own inputs"),
        ("bad port", "argument --port: must be an integer from 0 to 65535"),
        ("export not html", "--export must be an .html file"),
    ],
)
def test_view_bad_input_is_one_line(world, tmp_path, capsys, case, message):
    report_dir = tmp_path / "report"
    report_dir.mkdir()
    (report_dir / ".logs-output").write_text('{"written_by": "logs", "kind": "report"}\n')
    argv = {
        "missing map": ["view", tmp_path / "nope"],
        "gt without poses": ["view", world["map"], "--gt", world["dataset"], "--format", "nerfstudio"],
        "format without gt": ["view", world["map"], "--poses", world["poses"], "--format", "nerfstudio"],
        "report without view.json": ["view", report_dir],
        "report plus options": ["view", report_dir, "--poses", world["poses"]],
        "bad port": ["view", world["map"], "--port", "70000"],
        "export not html": ["view", world["map"], "--export", tmp_path / "x.png"],
    }[case]
    one_line_error(capsys, argv, message)


@needs_viser
def test_view_bad_pose_file_is_one_line(world, tmp_path, capsys):
    bad = tmp_path / "poses.txt"
    bad.write_text("images/v2 1 0 0\n")
    one_line_error(capsys, ["view", world["map"], "--poses", bad], "expected 'name qw qx qy qz tx ty tz'")


# ----------------------------------------------------------------------------------------------------------
# The report reopens the view; the static export
# ----------------------------------------------------------------------------------------------------------


@needs_viser
def test_eval_report_writes_view_json_that_logs_view_reopens(world, tmp_path, capsys):
    rep = tmp_path / "report"
    argv = ["eval", world["poses"], "--gt", world["dataset"], "--format", "nerfstudio"]
    argv += ["--diagnostics", world["diag"], "--report", rep, "--map", world["map"], "--overlays", "0"]
    assert cli.main([str(a) for a in argv]) == 0
    capsys.readouterr()
    spec = json.loads((rep / VIEW_JSON).read_text())
    assert spec == {
        "format": "logs-view",
        "version": 1,
        "map": str(world["map"].resolve()),
        "poses": str(world["poses"].resolve()),
        "diagnostics": str(world["diag"].resolve()),
        "gt": str(world["dataset"].resolve()),
        "gt_format": "nerfstudio",
        "query_list": None,
    }
    assert 'href="view.json"' in (rep / "index.html").read_text()

    # `logs view REPORT --export` builds the same scene as the explicit options.
    page = tmp_path / "view.html"
    assert cli.main(["view", str(rep), "--export", str(page), "--max-splats", "2000"]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and "3 queries" in out
    text = page.read_text()
    assert "window.__VISER_EMBED_DATA__=" in text  # viser's self-contained static export
    assert "&lt; 1 cm, 1°: 1" in text and "2,000 of 20,000 splats" in text and "1 failed" in text

    # Without --map there is nothing to reopen: no view.json.
    rep2 = tmp_path / "report2"
    assert cli.main([str(a) for a in argv[:-4]] + ["--report", str(rep2)]) == 0
    assert not (rep2 / VIEW_JSON).exists()


# ----------------------------------------------------------------------------------------------------------
# The viser adapter and the server
# ----------------------------------------------------------------------------------------------------------


@needs_viser
def test_show_scene_puts_everything_on_the_server_and_a_click_shows_the_overlay(world):
    from logs.view import server as view_server

    scene = full_scene(world, max_splats=3000)
    server = view_server.start_server(port=0)
    try:
        handles = view_server.show_scene(server, scene, world["room"])
        assert handles.splats is not None and len(handles.mapping) == 2 and len(handles.pnp) == 3
        assert sorted(handles.queries) == ["images/v2", "images/v3", "images/v4"]
        assert handles.segments is not None
        assert "3,000 splats of 20,000" in handles.gui["summary"].content
        assert "too few inliers (3)" in handles.gui["failures"].content
        assert "&lt; 2 cm, 2°: 1" in handles.gui["legend"].content

        # Clicking a query frustum selects it: details and the overlay (query | render) appear.
        click = handles.queries["images/v4"]._impl.click_cb[0].callback
        click(None)
        assert handles.gui["query"].value == "images/v4"
        details = handles.gui["details"].content
        assert "images/v4" in details and "refined: 10.00 cm" in details and "moved PnP → refined" in details
        overlay = handles.gui["overlay"]
        assert overlay.visible and overlay.image.shape == (report.OVERLAY_HEADER + HEIGHT, 2 * WIDTH + 4, 3)
        # A failed query can be chosen too: its reason, no overlay.
        handles.gui["query"].value = "images/v5"
        assert "too few inliers" in handles.gui["details"].content and not overlay.visible

        # The "show" boxes hide parts of the scene.
        handles.gui["show_splats"].value = False
        assert handles.splats.visible is False
    finally:
        view_server.stop_server(server)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_page(url: str, timeout: float = 30.0) -> str:
    deadline = time.time() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                return response.read().decode("utf-8", errors="replace")
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.2)


def test_ctrl_c_stops_the_server_with_one_line(world):
    pytest.importorskip("viser", reason="viser is not installed (pip install '.[view]')")
    port = _free_port()
    argv = [sys.executable, "-m", "logs", "view", str(world["map"]), "--poses", str(world["poses"])]
    argv += ["--port", str(port), "--max-splats", "2000"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"logs view: serving http://127.0.0.1:{port}:"), (line, proc.stderr.read())
        assert "2,000 splats, 2 mapping views, 3 of 3 queries placed" in line
        assert "<html" in _wait_for_page(f"http://127.0.0.1:{port}/").lower()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert [line for line in err.splitlines() if line.strip()] == ["logs view: interrupted"]
    assert out.strip() == ""  # viser's own "Server stopped" line is not printed
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=2):
        pass


# ----------------------------------------------------------------------------------------------------------
# The page in headless Chromium
# ----------------------------------------------------------------------------------------------------------

CYAN = (0.0, 0.75, 0.75)


def cyan_wall(tmp: Path) -> Path:
    """A map of a 3 m x 2 m wall of cyan splats 2 m in front of two mapping cameras."""
    xs, ys = np.meshgrid(np.arange(-1.5, 1.5001, 0.04), np.arange(-1.0, 1.0001, 0.04))
    means = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], axis=1).astype(np.float32)
    n = len(means)
    dc = (np.array(CYAN) - 0.5) / view_scene.SH_C0
    gaussians = _core.Gaussians(
        means,
        np.full((n, 3), math.log(0.03), np.float32),
        np.tile(np.float32([1.0, 0.0, 0.0, 0.0]), (n, 1)),
        np.full(n, 3.0, np.float32),
        np.tile(dc.astype(np.float32), (n, 1, 1)),
    )
    views = {"a": np.eye(4), "b": exp_se3(np.r_[0.3, 0.0, 0.0, 0.0, 0.05, 0.0])}
    return write_map(tmp / "wall", gaussians, views, tmp / "no-dataset")


def _canvas_check(pixels: np.ndarray) -> tuple[float, float]:
    """(pixel std, fraction of splat-coloured pixels) of the canvas left of the GUI panel, below the notice."""
    h, w = pixels.shape[:2]
    canvas = pixels[int(0.3 * h) : int(0.9 * h), : int(0.55 * w)].astype(np.float64)
    cyan = np.linalg.norm(canvas - 255.0 * np.array(CYAN), axis=2) < 60.0
    return float(canvas.std()), float(cyan.mean())


NO_CHROMIUM = "chromium is not installed (apt-get install chromium; .ci/run does)"


@needs_viser
@pytest.mark.skipif(CHROMIUM is None, reason=NO_CHROMIUM)
def test_served_page_draws_the_splats_in_headless_chromium(tmp_path):
    from headless_chromium import Chromium, save_png

    from logs.view import server as view_server

    scene = build_scene(Map.load(cyan_wall(tmp_path)), dataset_images=False)
    server = view_server.start_server("127.0.0.1", _free_port())
    try:
        view_server.show_scene(server, scene)
        url = f"http://127.0.0.1:{server.get_port()}/"
        assert "<html" in _wait_for_page(url).lower()
        with Chromium(800, 600) as browser:
            browser.open(url)
            # Polled: software WebGL on a busy machine takes a few seconds to draw the splats.
            image, drawn = browser.wait_for(
                lambda im: _canvas_check(im)[0] > 10.0 and _canvas_check(im)[1] > 0.05, timeout=45.0
            )
        save_png(image, tmp_path / "shot.png")
    finally:
        view_server.stop_server(server)
    std, cyan = _canvas_check(image)
    assert image.shape == (600, 800, 3)
    assert drawn, f"canvas pixel std {std:.1f}, splat colour on {100 * cyan:.1f}% of it (see {tmp_path})"
