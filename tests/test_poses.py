"""Tests of logs.poses: quaternion conversions, SE(3) helpers and pose files."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from logs import poses
from logs.errors import InputError
from logs.fileio import REGISTRY


def random_rotations(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_matrix()


def random_pose(rng: np.random.Generator) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    pose[:3, 3] = rng.normal(size=3) * 3.0
    return pose


def axis_angle_matrix(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def twist_matrix(delta: np.ndarray) -> np.ndarray:
    """The 4x4 se(3) matrix of [rho; phi], so that scipy's expm is an independent reference for exp_se3."""
    m = np.zeros((4, 4))
    m[:3, :3] = poses.skew(delta[3:])
    m[:3, 3] = delta[:3]
    return m


# ------------------------------------------------------------------------------------------------ quaternions


def test_input_error_is_value_error():
    with pytest.raises(ValueError):
        poses.quat_to_rotmat(np.zeros(4))


def test_quat_to_rotmat_matches_scipy_and_normalises():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4) * rng.uniform(0.1, 10.0)  # arbitrary norm
        expected = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy is xyzw
        np.testing.assert_allclose(poses.quat_to_rotmat(q), expected, atol=1e-14)


def test_quat_to_rotmat_hand_cases():
    np.testing.assert_allclose(poses.quat_to_rotmat([1, 0, 0, 0]), np.eye(3), atol=0)
    np.testing.assert_allclose(poses.quat_to_rotmat([0, 1, 0, 0]), np.diag([1.0, -1.0, -1.0]), atol=0)
    # 90 degrees about z: x -> y.
    c = math.sqrt(0.5)
    np.testing.assert_allclose(poses.quat_to_rotmat([c, 0, 0, c]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [1e-15, 0, 0, 0], [np.nan, 0, 0, 1], [1, 0, 0]])
def test_quat_to_rotmat_rejects_bad_input(bad):
    with pytest.raises(InputError):
        poses.quat_to_rotmat(np.array(bad, dtype=float))


def test_quaternion_round_trip_random_rotations():
    for r in random_rotations(500, seed=2):
        q = poses.rotmat_to_quat(r)
        assert q[0] >= 0.0
        assert abs(np.linalg.norm(q) - 1.0) < 1e-15
        np.testing.assert_allclose(poses.quat_to_rotmat(q), r, atol=1e-14)
        expected = Rotation.from_matrix(r).as_quat()  # xyzw
        expected = np.array([expected[3], *expected[:3]])
        expected *= np.sign(expected[0])
        np.testing.assert_allclose(q, expected, atol=1e-14)


def test_quaternion_q_and_minus_q_give_one_canonical_quaternion():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        a = poses.rotmat_to_quat(poses.quat_to_rotmat(q))
        b = poses.rotmat_to_quat(poses.quat_to_rotmat(-q))
        np.testing.assert_allclose(a, b, atol=1e-15)
        np.testing.assert_allclose(a, q * np.sign(q[0]), atol=1e-14)


@pytest.mark.parametrize(
    "axis",
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [0, 1, -1], [1, 1, 1], [-1, 2, -3], [-1, 0, 0]],
)
def test_quaternion_of_180_degree_rotations(axis):
    unit_axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    r = 2.0 * np.outer(unit_axis, unit_axis) - np.eye(3)  # exactly symmetric: w must come out exactly 0
    q = poses.rotmat_to_quat(r)
    first_nonzero = unit_axis[np.nonzero(unit_axis)[0][0]]
    expected = np.array([0.0, *(unit_axis * np.sign(first_nonzero))])
    np.testing.assert_allclose(q, expected, atol=1e-15)
    assert q[0] == 0.0 and not math.copysign(1.0, q[0]) < 0  # exactly +0.0
    np.testing.assert_allclose(poses.quat_to_rotmat(q), r, atol=1e-15)


def test_quaternion_near_180_and_near_0_degrees():
    for angle in [math.pi - 1e-9, math.pi - 1e-6, 1e-8, 1e-12, 0.0]:
        for axis in ([0.3, -0.5, 0.8], [0, 0, 1], [1, 0, 0]):
            r = axis_angle_matrix(axis, angle)
            q = poses.rotmat_to_quat(r)
            assert q[0] >= 0
            np.testing.assert_allclose(poses.quat_to_rotmat(q), r, atol=1e-15)
            assert abs(poses.rotation_angle(r) - angle) < 1e-14


def test_rotmat_to_quat_rejects_bad_shape_and_nan():
    with pytest.raises(InputError):
        poses.rotmat_to_quat(np.eye(4))
    bad = np.eye(3)
    bad[0, 1] = np.nan
    with pytest.raises(InputError):
        poses.rotmat_to_quat(bad)


def test_nearest_rotation_repairs_a_slightly_bent_matrix():
    r = random_rotations(1, seed=4)[0]
    bent = r + 4e-4 * np.random.default_rng(4).normal(size=(3, 3))
    fixed = poses.nearest_rotation(bent)
    np.testing.assert_allclose(fixed.T @ fixed, np.eye(3), atol=1e-14)
    assert np.linalg.det(fixed) > 0
    assert np.max(np.abs(fixed - r)) < 2e-3


# ------------------------------------------------------------------------------------------------ SO(3), SE(3)


def test_exp_so3_matches_scipy_and_log_inverts_it():
    rng = np.random.default_rng(5)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0, math.pi - 1e-6)
        phi = axis * angle
        r = poses.exp_so3(phi)
        np.testing.assert_allclose(r, Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(poses.log_so3(r), phi, atol=1e-12)


def test_so3_small_angles():
    phi = np.array([1e-8, -2e-8, 3e-9])
    r = poses.exp_so3(phi)
    np.testing.assert_allclose(r, np.eye(3) + poses.skew(phi), atol=1e-16)
    np.testing.assert_allclose(poses.log_so3(r), phi, rtol=1e-7, atol=1e-22)
    np.testing.assert_array_equal(poses.log_so3(np.eye(3)), np.zeros(3))
    for theta in [1e-4 * 0.999, 1e-4 * 1.001]:  # both sides of the Taylor switch
        phi = np.array([theta, 0.0, 0.0])
        np.testing.assert_allclose(poses.exp_so3(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-16)


def test_log_so3_at_180_degrees_has_angle_pi():
    for axis in ([1, 0, 0], [0, 1, 1], [1, -2, 3]):
        phi = poses.log_so3(axis_angle_matrix(axis, math.pi))
        assert abs(np.linalg.norm(phi) - math.pi) < 1e-15
        np.testing.assert_allclose(poses.exp_so3(phi), axis_angle_matrix(axis, math.pi), atol=1e-15)


def test_exp_se3_matches_matrix_exponential():
    rng = np.random.default_rng(6)
    for scale in [1e-9, 1e-5, 1e-3 * 0.999, 1e-3 * 1.001, 1e-2 * 0.999, 1e-2 * 1.001, 0.3, 1.0, 3.0]:
        for _ in range(5):
            delta = rng.normal(size=6)
            delta[3:] *= scale / np.linalg.norm(delta[3:])
            np.testing.assert_allclose(poses.exp_se3(delta), expm(twist_matrix(delta)), atol=1e-13)
            np.testing.assert_allclose(poses.log_se3(poses.exp_se3(delta)), delta, atol=1e-12)


def test_se3_translation_first_convention():
    pose = poses.exp_se3(np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(pose, poses.make_pose(np.eye(3), [1.0, 2.0, 3.0]))
    pose = poses.exp_se3(np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_array_equal(pose[:3, 3], np.zeros(3))


def test_left_jacobian_inverse():
    for theta in [0.0, 1e-6, 0.00999, 0.01001, 0.5, 2.0, math.pi, 4.0]:
        phi = np.array([0.6, -0.8, 0.0]) * theta
        product = poses.so3_left_jacobian_inv(phi) @ poses.so3_left_jacobian(phi)
        np.testing.assert_allclose(product, np.eye(3), atol=1e-13)


def test_invert_camera_center_and_perturb():
    rng = np.random.default_rng(7)
    for _ in range(20):
        pose = random_pose(rng)
        np.testing.assert_allclose(poses.invert(pose) @ pose, np.eye(4), atol=1e-14)
        np.testing.assert_allclose(poses.invert(pose)[:3, 3], poses.camera_center(pose), atol=1e-15)
        # The centre projects to the camera origin.
        np.testing.assert_allclose(pose @ [*poses.camera_center(pose), 1.0], [0, 0, 0, 1], atol=1e-14)
        delta = rng.normal(size=6) * 0.2
        np.testing.assert_allclose(poses.perturb(pose, delta), expm(twist_matrix(delta)) @ pose, atol=1e-13)
    # Hand case: pure translation of the camera frame by +1 in z moves the centre by -1 along the optical axis.
    pose = np.eye(4)
    moved = poses.perturb(pose, np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(poses.camera_center(moved), [0.0, 0.0, -1.0])


def test_check_pose():
    pose = random_pose(np.random.default_rng(8))
    assert poses.check_pose(pose).dtype == np.float64
    assert poses.check_pose(pose.astype(np.float32)).dtype == np.float64
    for bad in [pose[:3], np.where(np.eye(4) > 0, np.nan, pose), pose * 2.0, np.diag([1.0, 1.0, -1.0, 1.0])]:
        with pytest.raises(InputError):
            poses.check_pose(bad)
    bottom = pose.copy()
    bottom[3, 0] = 0.5
    with pytest.raises(InputError):
        poses.check_pose(bottom)


# ------------------------------------------------------------------------------------------------ pose files


def test_pose_file_round_trip(tmp_path):
    rng = np.random.default_rng(9)
    names = [f"seq-01/frame-{i:06d}" for i in range(30)] + ["IMG_4026", "a.png"]
    written = {name: random_pose(rng) for name in names}
    written["identity"] = np.eye(4)
    written["flip"] = poses.make_pose(np.diag([1.0, -1.0, -1.0]), [0.1, 1e-300, -7.25e10])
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
    quarter = poses.pose_from_qt([math.sqrt(0.5), 0, 0, math.sqrt(0.5)], [1.0, 2.0, 0.1])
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
    np.testing.assert_array_equal(read["a"], poses.make_pose(np.eye(3), [1, 2, 3]))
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
