"""Tests of logs.geometry: quaternion conversions, SE(3) helpers, the rigidity rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from logs import geometry
from logs.errors import DatasetError, InputError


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
    m[:3, :3] = geometry.skew(delta[3:])
    m[:3, 3] = delta[:3]
    return m


# ------------------------------------------------------------------------------------------------ quaternions


def test_input_error_is_value_error():
    with pytest.raises(ValueError):
        geometry.quat_to_rotmat(np.zeros(4))


def test_quat_to_rotmat_matches_scipy_and_normalises():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4) * rng.uniform(0.1, 10.0)  # arbitrary norm
        expected = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy is xyzw
        np.testing.assert_allclose(geometry.quat_to_rotmat(q), expected, atol=1e-14)


def test_quat_to_rotmat_hand_cases():
    np.testing.assert_allclose(geometry.quat_to_rotmat([1, 0, 0, 0]), np.eye(3), atol=0)
    np.testing.assert_allclose(geometry.quat_to_rotmat([0, 1, 0, 0]), np.diag([1.0, -1.0, -1.0]), atol=0)
    # 90 degrees about z: x -> y.
    c = math.sqrt(0.5)
    np.testing.assert_allclose(geometry.quat_to_rotmat([c, 0, 0, c]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [1e-15, 0, 0, 0], [np.nan, 0, 0, 1], [1, 0, 0]])
def test_quat_to_rotmat_rejects_bad_input(bad):
    with pytest.raises(InputError):
        geometry.quat_to_rotmat(np.array(bad, dtype=float))


def test_quaternion_round_trip_random_rotations():
    for r in random_rotations(500, seed=2):
        q = geometry.rotmat_to_quat(r)
        assert q[0] >= 0.0
        assert abs(np.linalg.norm(q) - 1.0) < 1e-15
        np.testing.assert_allclose(geometry.quat_to_rotmat(q), r, atol=1e-14)
        expected = Rotation.from_matrix(r).as_quat()  # xyzw
        expected = np.array([expected[3], *expected[:3]])
        expected *= np.sign(expected[0])
        np.testing.assert_allclose(q, expected, atol=1e-14)


def test_quaternion_q_and_minus_q_give_one_canonical_quaternion():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        a = geometry.rotmat_to_quat(geometry.quat_to_rotmat(q))
        b = geometry.rotmat_to_quat(geometry.quat_to_rotmat(-q))
        np.testing.assert_allclose(a, b, atol=1e-15)
        np.testing.assert_allclose(a, q * np.sign(q[0]), atol=1e-14)


@pytest.mark.parametrize(
    "axis",
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [0, 1, -1], [1, 1, 1], [-1, 2, -3], [-1, 0, 0]],
)
def test_quaternion_of_180_degree_rotations(axis):
    unit_axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    r = 2.0 * np.outer(unit_axis, unit_axis) - np.eye(3)  # exactly symmetric: w must come out exactly 0
    q = geometry.rotmat_to_quat(r)
    first_nonzero = unit_axis[np.nonzero(unit_axis)[0][0]]
    expected = np.array([0.0, *(unit_axis * np.sign(first_nonzero))])
    np.testing.assert_allclose(q, expected, atol=1e-15)
    assert q[0] == 0.0 and not math.copysign(1.0, q[0]) < 0  # exactly +0.0
    np.testing.assert_allclose(geometry.quat_to_rotmat(q), r, atol=1e-15)


def test_quaternion_near_180_and_near_0_degrees():
    for angle in [math.pi - 1e-9, math.pi - 1e-6, 1e-8, 1e-12, 0.0]:
        for axis in ([0.3, -0.5, 0.8], [0, 0, 1], [1, 0, 0]):
            r = axis_angle_matrix(axis, angle)
            q = geometry.rotmat_to_quat(r)
            assert q[0] >= 0
            np.testing.assert_allclose(geometry.quat_to_rotmat(q), r, atol=1e-15)
            assert abs(geometry.rotation_angle(r) - angle) < 1e-14


def test_rotmat_to_quat_rejects_bad_shape_and_nan():
    with pytest.raises(InputError):
        geometry.rotmat_to_quat(np.eye(4))
    bad = np.eye(3)
    bad[0, 1] = np.nan
    with pytest.raises(InputError):
        geometry.rotmat_to_quat(bad)


def test_nearest_rotation_repairs_a_slightly_bent_matrix():
    r = random_rotations(1, seed=4)[0]
    bent = r + 4e-4 * np.random.default_rng(4).normal(size=(3, 3))
    fixed = geometry.nearest_rotation(bent)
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
        r = geometry.exp_so3(phi)
        np.testing.assert_allclose(r, Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(geometry.log_so3(r), phi, atol=1e-12)


def test_so3_small_angles():
    phi = np.array([1e-8, -2e-8, 3e-9])
    r = geometry.exp_so3(phi)
    np.testing.assert_allclose(r, np.eye(3) + geometry.skew(phi), atol=1e-16)
    np.testing.assert_allclose(geometry.log_so3(r), phi, rtol=1e-7, atol=1e-22)
    np.testing.assert_array_equal(geometry.log_so3(np.eye(3)), np.zeros(3))
    for theta in [1e-4 * 0.999, 1e-4 * 1.001]:  # both sides of the Taylor switch
        phi = np.array([theta, 0.0, 0.0])
        np.testing.assert_allclose(geometry.exp_so3(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-16)


def test_log_so3_at_180_degrees_has_angle_pi():
    for axis in ([1, 0, 0], [0, 1, 1], [1, -2, 3]):
        phi = geometry.log_so3(axis_angle_matrix(axis, math.pi))
        assert abs(np.linalg.norm(phi) - math.pi) < 1e-15
        np.testing.assert_allclose(geometry.exp_so3(phi), axis_angle_matrix(axis, math.pi), atol=1e-15)


def test_exp_se3_matches_matrix_exponential():
    rng = np.random.default_rng(6)
    for scale in [1e-9, 1e-5, 1e-3 * 0.999, 1e-3 * 1.001, 1e-2 * 0.999, 1e-2 * 1.001, 0.3, 1.0, 3.0]:
        for _ in range(5):
            delta = rng.normal(size=6)
            delta[3:] *= scale / np.linalg.norm(delta[3:])
            np.testing.assert_allclose(geometry.exp_se3(delta), expm(twist_matrix(delta)), atol=1e-13)
            np.testing.assert_allclose(geometry.log_se3(geometry.exp_se3(delta)), delta, atol=1e-12)


def test_se3_translation_first_convention():
    pose = geometry.exp_se3(np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(pose, geometry.make_pose(np.eye(3), [1.0, 2.0, 3.0]))
    pose = geometry.exp_se3(np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_array_equal(pose[:3, 3], np.zeros(3))


def test_left_jacobian_inverse():
    for theta in [0.0, 1e-6, 0.00999, 0.01001, 0.5, 2.0, math.pi, 4.0]:
        phi = np.array([0.6, -0.8, 0.0]) * theta
        product = geometry.so3_left_jacobian_inv(phi) @ geometry.so3_left_jacobian(phi)
        np.testing.assert_allclose(product, np.eye(3), atol=1e-13)


def test_invert_camera_center_and_perturb():
    rng = np.random.default_rng(7)
    for _ in range(20):
        pose = random_pose(rng)
        np.testing.assert_allclose(geometry.invert(pose) @ pose, np.eye(4), atol=1e-14)
        np.testing.assert_allclose(geometry.invert(pose)[:3, 3], geometry.camera_center(pose), atol=1e-15)
        # The centre projects to the camera origin.
        np.testing.assert_allclose(pose @ [*geometry.camera_center(pose), 1.0], [0, 0, 0, 1], atol=1e-14)
        delta = rng.normal(size=6) * 0.2
        np.testing.assert_allclose(
            geometry.perturb(pose, delta), expm(twist_matrix(delta)) @ pose, atol=1e-13
        )
    # Hand case: pure translation of the camera frame by +1 in z moves the centre by -1 along the optical axis.
    pose = np.eye(4)
    moved = geometry.perturb(pose, np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(geometry.camera_center(moved), [0.0, 0.0, -1.0])


def test_check_pose():
    pose = random_pose(np.random.default_rng(8))
    assert geometry.check_pose(pose).dtype == np.float64
    assert geometry.check_pose(pose.astype(np.float32)).dtype == np.float64
    for bad in [pose[:3], np.where(np.eye(4) > 0, np.nan, pose), pose * 2.0, np.diag([1.0, 1.0, -1.0, 1.0])]:
        with pytest.raises(InputError):
            geometry.check_pose(bad)
    bottom = pose.copy()
    bottom[3, 0] = 0.5
    with pytest.raises(InputError):
        geometry.check_pose(bottom)


# ------------------------------------------------------------------------------------------------ pose files


def test_resized_image_sizes_follow_the_core():
    from logs import _core
    from logs.datasets.base import Intrinsics

    for width, height in [(640, 480), (504, 378), (189, 95), (7, 3), (1, 1)]:
        for factor in [0.5, 0.25, 0.125, 1 / 3, 0.75, 2.0, 1 / 8]:
            ours = Intrinsics(500.0, 500.0, width / 2, height / 2, width, height).scaled(factor)
            core = _core.Camera(500.0, 500.0, width / 2, height / 2, width, height).scaled(factor)
            assert (ours.width, ours.height) == (core.width, core.height), (width, height, factor)
            assert (ours.width, ours.height) == geometry.scaled_size(width, height, factor)
    assert geometry.scaled_size(189, 95, 0.5) == (95, 48), "half away from zero, not half to even"


def test_python_and_the_core_agree_on_what_is_rigid():
    from logs import _core

    gaussians = _core.synthetic_room(200, 0, _core.Camera(50, 50, 16, 12, 32, 24), np.eye(4), 0)
    camera = _core.Camera(50, 50, 16, 12, 32, 24)
    for deviation, rigid in [(0.2 * geometry.RIGID_TOLERANCE, True), (5 * geometry.RIGID_TOLERANCE, False)]:
        pose = np.eye(4)
        pose[0, 0] += deviation
        if rigid:
            geometry.check_pose(pose)
            _core.render(gaussians, camera, pose)
        else:
            with pytest.raises(InputError):
                geometry.check_pose(pose)
            with pytest.raises(InputError):
                _core.render(gaussians, camera, pose)


def test_repair_rotation_repairs_dataset_rotations_and_refuses_wrong_ones():
    bent = geometry.exp_so3(np.array([0.1, -0.2, 0.3])) + 2e-4
    fixed = geometry.repair_rotation(bent, "pose.txt")
    geometry.check_pose(geometry.make_pose(fixed, np.zeros(3)))
    with pytest.raises(DatasetError, match="pose.txt: rotation is not orthonormal"):
        geometry.repair_rotation(2 * np.eye(3), "pose.txt")
    with pytest.raises(DatasetError, match="reflection"):
        geometry.repair_rotation(np.diag([1.0, 1.0, -1.0]), "pose.txt")
