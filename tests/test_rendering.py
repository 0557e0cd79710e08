"""`logs render`: every output's PNG size and dtype, pose and camera sources, bad input → exit 2, no file."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from synthetic_scene import HEIGHT, INTRINSICS, WIDTH, camera, make_room, write_map

from logs import _core, cli, rendering
from logs.datasets import load_depth
from logs.errors import InputError
from logs.geometry import exp_se3
from logs.poses import format_pose_line, write_poses

SIDE = exp_se3(np.array([0.1, 0.0, 0.05, 0.0, 0.15, 0.0]))


@pytest.fixture(scope="module")
def map_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("render")
    return write_map(tmp / "map", make_room(20000), {"view-000.color.png": np.eye(4), "view-001": SIDE})


def run_cli(monkeypatch, *argv) -> int:
    monkeypatch.setattr(cli, "COMMANDS", {"render": cli.COMMANDS["render"]})
    return cli.main(["render", *[str(a) for a in argv]])


def read_png(path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im)


def test_color_matches_the_core_render(map_dir, tmp_path, monkeypatch):
    out = tmp_path / "c.png"
    assert run_cli(monkeypatch, map_dir, "--view", "view-000", "--out", out) == 0
    image = read_png(out)
    assert image.shape == (HEIGHT, WIDTH, 3) and image.dtype == np.uint8
    expected = _core.render(_core.Gaussians.load(map_dir / "gaussians.ply"), camera(), np.eye(4)).color
    np.testing.assert_array_equal(image, rendering.color_to_uint8(expected))
    assert not list(tmp_path.glob(".*.tmp"))


def test_depth_is_16_bit_millimetres_and_reads_back(map_dir, tmp_path, monkeypatch):
    out = tmp_path / "d.png"
    assert run_cli(monkeypatch, map_dir, "--view", "view-000", "--output", "depth", "--out", out) == 0
    image = read_png(out)
    assert image.shape == (HEIGHT, WIDTH) and image.dtype == np.uint16
    valid = image > 0
    assert valid.mean() > 0.5
    assert 900 < np.median(image[valid]) < 6500  # the room: 1 to 6 m from the camera
    metres = load_depth(out, 1000.0)
    np.testing.assert_allclose(metres[valid], image[valid] / 1000.0, rtol=1e-6)


def test_depth_colormap_and_occupancy(map_dir, tmp_path, monkeypatch):
    out = tmp_path / "dc.png"
    assert (
        run_cli(monkeypatch, map_dir, "--view", "view-001", "--output", "depth", "--colormap", "--out", out)
        == 0
    )
    image = read_png(out)
    assert image.shape == (HEIGHT, WIDTH, 3) and image.dtype == np.uint8 and image.max() > 0
    out = tmp_path / "o.png"
    assert run_cli(monkeypatch, map_dir, "--view", "view-001", "--output", "occupancy", "--out", out) == 0
    image = read_png(out)
    assert image.shape == (HEIGHT, WIDTH) and image.dtype == np.uint8 and image.mean() > 128


def test_pose_string_pose_file_and_view_agree(map_dir, tmp_path, monkeypatch):
    line = format_pose_line("view-001", SIDE).split()
    outs = [tmp_path / f"{k}.png" for k in "abc"]
    assert run_cli(monkeypatch, map_dir, "--pose", " ".join(line[1:]), "--out", outs[0]) == 0
    write_poses(tmp_path / "poses.txt", {"q/view-001": SIDE, "other": np.eye(4)})
    # A name with an image suffix finds the pose-file entry without one.
    assert (
        run_cli(
            monkeypatch,
            map_dir,
            "--pose-file",
            tmp_path / "poses.txt",
            "--name",
            "q/view-001.jpg",
            "--out",
            outs[1],
        )
        == 0
    )
    assert run_cli(monkeypatch, map_dir, "--view", "view-001.color.png", "--out", outs[2]) == 0
    a, b, c = (read_png(p) for p in outs)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_custom_intrinsics_downscale_and_bare_ply(map_dir, tmp_path, monkeypatch):
    out = tmp_path / "s.png"
    args = ["--pose", "1 0 0 0 0 0 0", "--intrinsics", "40 40 20 15", "--size", "40x30"]
    assert run_cli(monkeypatch, map_dir, *args, "--out", out) == 0
    assert read_png(out).shape == (30, 40, 3)
    assert run_cli(monkeypatch, map_dir, "--view", "view-000", "--downscale", "2", "--out", out) == 0
    assert read_png(out).shape == (INTRINSICS.scaled(0.5).height, INTRINSICS.scaled(0.5).width, 3)
    assert run_cli(monkeypatch, map_dir / "gaussians.ply", *args, "--output", "occupancy", "--out", out) == 0
    assert read_png(out).shape == (30, 40)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pose-file", "{tmp}/poses.txt", "--name", "nobody"], "no 'nobody'"),
        (["--view", "view-999"], "no 'view-999'"),
        (["--pose", "1 0 0"], "--pose must be 7 numbers"),
        (["--pose", "1 0 0 0 a b c"], "--pose must be 7 numbers"),
        (["--pose", "0 0 0 0 1 2 3"], "zero quaternion"),
        (["--pose-file", "{tmp}/poses.txt"], "--pose-file needs --name"),
        (["--pose-file", "{tmp}/none.txt", "--name", "x"], "pose file not found"),
        (["--view", "view-000", "--intrinsics", "1 1 1 1"], "--intrinsics and --size go together"),
        (["--view", "view-000", "--intrinsics", "1 1 1 1", "--size", "12"], "--size must look like"),
        (["--view", "view-000", "--downscale", "0.5"], "argument --downscale: must be a number >= 1"),
        (["--view", "view-000", "--colormap"], "--colormap is for --output depth"),
        (["--view", "view-000", "--output", "depth", "--colormap", "nocmap"], "unknown colormap"),
        (["--view", "view-000", "--out", "{tmp}/x.jpg"], "must be a .png"),
        (["--view", "view-000", "--out", "{tmp}/no/such/x.png"], "such does not exist"),
    ],
)
def test_bad_input_exits_2_with_message_and_no_file(map_dir, tmp_path, monkeypatch, capsys, args, message):
    write_poses(tmp_path / "poses.txt", {"someone": np.eye(4)})
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out.png")]
    assert run_cli(monkeypatch, map_dir, *args) == 2
    err = capsys.readouterr().err
    assert err.startswith("logs render: error:") and message in err, err
    assert not [p for p in tmp_path.rglob("*") if p.suffix in (".png", ".jpg", ".tmp")]


def test_missing_map_exits_2(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out.png"
    assert run_cli(monkeypatch, tmp_path / "nomap", "--pose", "1 0 0 0 0 0 0", "--out", out) == 2
    assert "map not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert run_cli(monkeypatch, tmp_path / "empty", "--pose", "1 0 0 0 0 0 0", "--out", out) == 2
    assert "no gaussians.ply" in capsys.readouterr().err
    assert not out.exists()


def test_helpers():
    assert rendering.parse_pose("2 0 0 0 1 2 3")[:3, 3].tolist() == [1.0, 2.0, 3.0]  # quaternion normalised
    with pytest.raises(InputError, match="positive"):
        rendering.parse_intrinsics("0 1 1 1", "4x4")
    depth = rendering.expected_depth(np.array([[1.0, 0.2]]), np.array([[0.5, 0.1]]))
    assert depth.tolist() == [[2.0, 0.0]]
    assert rendering.depth_to_uint16_mm(np.array([[0.0012, 100.0, -1.0]])).tolist() == [[1, 65534, 0]]
