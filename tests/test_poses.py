"""Tests of logs.poses: pose files."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from test_geometry import random_pose  # the tests' one random rigid pose

from logs import geometry, poses
from logs.errors import InputError
from logs.fileio import REGISTRY

# ------------------------------------------------------------------------------------------------ quaternions


def test_pose_file_round_trip(tmp_path):
    rng = np.random.default_rng(9)
    names = [f"seq-01/frame-{i:06d}" for i in range(30)] + ["IMG_4026", "a.png"]
    written = {name: random_pose(rng) for name in names}
    written["identity"] = np.eye(4)
    written["flip"] = geometry.make_pose(np.diag([1.0, -1.0, -1.0]), [0.1, 1e-300, -7.25e10])
    path = tmp_path / "poses.txt"
    poses.write_poses(path, written)
    read = poses.read_poses(path)
    assert set(read) == set(written)
    for name, pose in written.items():
        assert read[name].dtype == np.float64 and read[name].shape == (4, 4)
        np.testing.assert_array_equal(read[name][:3, 3], pose[:3, 3])  # translations exact
        np.testing.assert_allclose(read[name], pose, atol=1e-15)
        np.testing.assert_array_equal(read[name][3], [0, 0, 0, 1])
    # Writing what was read gives the same names and translations, quaternions to within rounding.
    again = tmp_path / "again.txt"
    poses.write_poses(again, read)
    for line_a, line_b in zip(path.read_text().splitlines(), again.read_text().splitlines(), strict=True):
        a, b = line_a.split(), line_b.split()
        assert a[0] == b[0] and a[5:] == b[5:]
        np.testing.assert_allclose(np.array(a[1:5], float), np.array(b[1:5], float), atol=1e-15)


def test_pose_file_format(tmp_path):
    path = tmp_path / "poses.txt"
    quarter = geometry.pose_from_qt([math.sqrt(0.5), 0, 0, math.sqrt(0.5)], [1.0, 2.0, 0.1])
    poses.write_poses(path, {"b": np.eye(4), "a": quarter})
    lines = path.read_text().splitlines()
    assert lines[0].split()[0] == "a" and lines[1].split()[0] == "b"  # sorted
    assert lines[1] == "b 1.0 0.0 0.0 0.0 0.0 0.0 0.0"
    fields = lines[0].split()
    assert len(fields) == 8
    assert float(fields[1]) == pytest.approx(math.sqrt(0.5), abs=1e-15)
    assert fields[5:] == ["1.0", "2.0", "0.1"]  # shortest round-trip repr, full precision
    assert path.read_text().endswith("\n")


def test_pose_file_write_quaternion_has_nonnegative_w(tmp_path):
    path = tmp_path / "poses.txt"
    rng = np.random.default_rng(10)
    poses.write_poses(path, {f"q{i}": random_pose(rng) for i in range(50)})
    for line in path.read_text().splitlines():
        assert float(line.split()[1]) >= 0.0


@pytest.mark.parametrize("name", ["with space", "tab\there", "new\nline", "", "#comment", " lead"])
def test_write_poses_rejects_bad_names(tmp_path, name):
    path = tmp_path / "poses.txt"
    with pytest.raises(InputError):
        poses.write_poses(path, {"ok": np.eye(4), name: np.eye(4)})
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []  # no temp file left behind


def test_write_poses_rejects_non_rigid_pose_and_keeps_old_file(tmp_path):
    path = tmp_path / "poses.txt"
    poses.write_poses(path, {"a": np.eye(4)})
    before = path.read_text()
    with pytest.raises(InputError, match="'b'"):
        poses.write_poses(path, {"a": np.eye(4), "b": np.diag([2.0, 1.0, 1.0, 1.0])})
    with pytest.raises(InputError):
        poses.write_poses(path, {"a": np.full((4, 4), np.nan)})
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [REGISTRY, "poses.txt"]


def test_write_poses_is_atomic_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "poses.txt"
    poses.write_poses(path, {"a": np.eye(4)})
    before = path.read_text()

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        poses.write_poses(path, {"b": np.eye(4)})
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [REGISTRY, "poses.txt"]


def test_read_poses_comments_blank_lines_and_normalisation(tmp_path):
    path = tmp_path / "poses.txt"
    path.write_text(
        "# name qw qx qy qz tx ty tz\n"
        "\n"
        "   \n"
        "a 2 0 0 0 1 2 3\n"  # non-unit quaternion: normalised
        "  # indented comment\n"
        "b\t0 0 0 5 0 0 0\r\n"  # tabs and CRLF are fine
    )
    read = poses.read_poses(path)
    assert list(read) == ["a", "b"]
    np.testing.assert_array_equal(read["a"], geometry.make_pose(np.eye(3), [1, 2, 3]))
    np.testing.assert_array_equal(read["b"][:3, :3], np.diag([-1.0, -1.0, 1.0]))


@pytest.mark.parametrize(
    ("bad_line", "message"),
    [
        ("c 1 0 0 0 1 2", "8 fields"),
        ("c 1 0 0 0 1 2 3 4", "8 fields"),
        ("c 1 0 0 zero 1 2 3", "cannot parse"),
        ("c 1 0 0 0 nan 2 3", "non-finite"),
        ("c 1 0 0 0 inf 2 3", "non-finite"),
        ("c 0 0 0 0 1 2 3", "zero quaternion"),
        ("a 1 0 0 0 1 2 3", "duplicate"),
    ],
)
def test_read_poses_malformed_lines_name_file_and_line(tmp_path, bad_line, message):
    path = tmp_path / "poses.txt"
    path.write_text("# header\na 1 0 0 0 0 0 0\n\n" + bad_line + "\nd 1 0 0 0 0 0 0\n")
    with pytest.raises(InputError, match=message) as info:
        poses.read_poses(path)
    assert f"{path}:4" in str(info.value)


def test_read_poses_missing_file_and_empty_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        poses.read_poses(tmp_path / "nope.txt")
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    assert poses.read_poses(empty) == {}
    poses.write_poses(tmp_path / "none.txt", {})
    assert (tmp_path / "none.txt").read_text() == ""
