"""Frame alignment (`logs.alignment`): the correction from the map's frame to the given poses' frame."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from logs.alignment import Anchors, nearest_other_distance
from logs.errors import InputError
from logs.geometry import exp_se3, invert


def _look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam_from_world of a camera at `centre` whose optical axis (+z) points at `target`."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    rot = np.stack([x, np.cross(z, x), z])  # rows: camera axes in the world
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, -rot @ centre
    return pose


def _trajectory(n: int = 8) -> list[np.ndarray]:
    """Cameras along an arc, all looking at the origin (a robot circling a table)."""
    angles = np.linspace(0.0, 1.5, n)
    return [_look_at(np.array([2 * np.sin(a), -0.3, -2 * np.cos(a)]), np.zeros(3)) for a in angles]


def test_a_rigid_offset_between_the_frames_is_undone_exactly():
    rng = np.random.default_rng(0)
    given = _trajectory()
    map_from_given = exp_se3(np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.01, 3)]))
    # Map world → given world is A = map_from_given⁻¹; the map renders view i best at T_i A.
    a = invert(map_from_given)
    anchors = Anchors([f"v{i}" for i in range(len(given))], given, [t @ a for t in given])
    query_given = _look_at(np.array([1.0, -0.2, -1.8]), np.zeros(3))
    aligned, info = anchors.align_pose(query_given @ a)
    np.testing.assert_allclose(aligned, query_given, atol=1e-9)
    assert len(info.anchors) == 3 and info.translation > 0.005


def test_consistent_poses_leave_the_refined_pose_unchanged():
    given = _trajectory()
    anchors = Anchors([f"v{i}" for i in range(len(given))], given, given)
    query = _look_at(np.array([0.5, -0.1, -2.1]), np.zeros(3))
    aligned, info = anchors.align_pose(query)
    np.testing.assert_allclose(aligned, query, atol=1e-12)
    assert info.translation < 1e-12 and info.rotation_deg < 1e-9


def test_a_mapping_view_at_its_map_optimal_pose_gets_its_given_pose():
    rng = np.random.default_rng(1)
    given = _trajectory()
    # Each view off by its own small error (an inconsistent trajectory), not one rigid offset.
    map_optimal = [exp_se3(rng.normal(0, 0.01, 6)) @ t for t in given]
    anchors = Anchors([f"v{i}" for i in range(len(given))], given, map_optimal, k=1)
    for i in range(len(given)):
        aligned, info = anchors.align_pose(map_optimal[i])
        assert info.anchors == [f"v{i}"]
        np.testing.assert_allclose(aligned, given[i], atol=1e-9)


def test_anchors_are_the_nearest_views_looking_the_same_way():
    given = _trajectory(4)
    # A fifth view at the query's position but looking the opposite way: it sees another part of the scene.
    query = _look_at(np.array([2 * np.sin(0.5), -0.3, -2 * np.cos(0.5)]), np.zeros(3))
    centre = -query[:3, :3].T @ query[:3, 3]
    behind = _look_at(centre, 2 * centre)
    names = ["a", "b", "c", "d", "behind"]
    anchors = Anchors(names, [*given, behind], [*given, behind], k=2)
    _, info = anchors.align_pose(query)
    assert "behind" not in info.anchors and len(info.anchors) == 2
    assert abs(sum(info.weights) - 1.0) < 1e-12 and info.weights[0] >= info.weights[1]


def test_anchor_lists_must_match():
    given = _trajectory(3)
    with pytest.raises(InputError, match="as many"):
        Anchors(["a", "b", "c"], given, given[:2])
    with pytest.raises(InputError, match="≥ 1"):
        Anchors(["a", "b", "c"], given, given, k=0)


def test_anchor_weights_do_not_depend_on_the_map_units():
    rng = np.random.default_rng(2)
    given = _trajectory()
    map_optimal = [exp_se3(rng.normal(0, 0.01, 6)) @ t for t in given]
    query = _look_at(np.array([1.0, -0.2, -1.8]), np.zeros(3))

    def scaled(pose: np.ndarray, s: float) -> np.ndarray:
        out = pose.copy()
        out[:3, 3] *= s
        return out

    names = [f"v{i}" for i in range(len(given))]
    _, metres = Anchors(names, given, map_optimal).align_pose(query)
    big = Anchors(names, [scaled(t, 100) for t in given], [scaled(t, 100) for t in map_optimal])
    _, centimetres = big.align_pose(scaled(query, 100))
    assert centimetres.anchors == metres.anchors
    np.testing.assert_allclose(centimetres.weights, metres.weights, rtol=1e-9)
    np.testing.assert_allclose(centimetres.translation, 100 * metres.translation, rtol=1e-6)


def test_nearest_other_distance_matches_a_kd_tree_across_blocks():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(300, 3))  # more than one block of rows
    points[7] = points[250]  # a duplicate: distance 0 to the other, not to itself
    expected = cKDTree(points).query(points, k=2)[0][:, 1]
    np.testing.assert_allclose(nearest_other_distance(points), expected, rtol=1e-12, atol=1e-15)
    assert nearest_other_distance(points)[7] == 0.0


def test_the_localize_command_does_not_load_scipy():
    # scipy costs about 40 MB resident; only mapping needs it (issue 13's memory bound). The CLI imports only
    # the module of the command it runs.
    code = (
        "import sys; from logs import cli; rc = cli.main(['localize', '--help']);"
        "sys.exit(3 if 'scipy' in sys.modules or 'logs.mapping' in sys.modules else rc)"
    )
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0
