"""Tests of logs.perturb: ranges, distribution, determinism, and exact errors of the perturbed poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from logs import geometry
from logs import perturb as pt
from logs.errors import InputError
from logs.evaluate import pose_errors


def motion_of(deltas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation vectors [n, 3] of exp_se3(delta) and rotation vectors [n, 3] of each tangent."""
    translations = np.array([geometry.exp_se3(d)[:3, 3] for d in deltas])
    return translations, deltas[:, 3:]


def random_pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return geometry.make_pose(Rotation.random(random_state=seed).as_matrix(), rng.normal(size=3) * 2.0)


def test_shape_dtype_and_empty():
    d = pt.sample_perturbations(7)
    assert d.shape == (7, 6) and d.dtype == np.float64
    assert pt.sample_perturbations(0).shape == (0, 6)


def test_determinism_with_seed():
    a = pt.sample_perturbations(100, (0.1, 0.2), (20, 40), seed=3)
    b = pt.sample_perturbations(100, (0.1, 0.2), (20, 40), seed=3)
    c = pt.sample_perturbations(100, (0.1, 0.2), (20, 40), seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # The first rows do not depend on n.
    np.testing.assert_array_equal(
        pt.sample_perturbations(10, seed=5)[:3], pt.sample_perturbations(3, seed=5)[:3]
    )


@pytest.mark.parametrize("preset", ["small", "medium"])
def test_ranges_over_many_samples(preset):
    p = pt.PRESETS[preset]
    deltas = pt.sample_preset(preset, 4000, seed=11)
    translations, rotvecs = motion_of(deltas)
    magnitudes = np.linalg.norm(translations, axis=1)
    angles = np.degrees(np.linalg.norm(rotvecs, axis=1))
    (t_lo, t_hi), (r_lo, r_hi) = p.t_range, p.r_range_deg
    assert magnitudes.min() >= t_lo and magnitudes.max() <= t_hi
    assert angles.min() >= r_lo and angles.max() <= r_hi
    # The ranges are covered to their ends ...
    assert magnitudes.min() < t_lo + 0.01 * (t_hi - t_lo) and magnitudes.max() > t_hi - 0.01 * (t_hi - t_lo)
    assert angles.min() < r_lo + 0.01 * (r_hi - r_lo) and angles.max() > r_hi - 0.01 * (r_hi - r_lo)
    # ... uniformly (Kolmogorov-Smirnov against the uniform distribution; fixed seed, so deterministic).
    assert stats.kstest(magnitudes, stats.uniform(t_lo, t_hi - t_lo).cdf).pvalue > 0.01
    assert stats.kstest(angles, stats.uniform(r_lo, r_hi - r_lo).cdf).pvalue > 0.01


def test_axes_and_directions_are_uniform_on_the_sphere():
    deltas = pt.sample_perturbations(20000, (0.1, 0.2), (20.0, 40.0), seed=12)
    translations, rotvecs = motion_of(deltas)
    for vectors in (translations, rotvecs):
        units = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
        assert np.all(np.abs(units.mean(axis=0)) < 0.02)
        np.testing.assert_allclose(units.T @ units / len(units), np.eye(3) / 3.0, atol=0.02)
        # Each coordinate of a uniform unit vector is uniform on [-1, 1] (Archimedes).
        assert stats.kstest(units[:, 2], stats.uniform(-1.0, 2.0).cdf).pvalue > 0.01


@pytest.mark.parametrize("preset", ["small", "medium"])
def test_pose_errors_of_the_perturbed_pose_are_exactly_the_sampled_ones(preset):
    deltas = pt.sample_preset(preset, 300, seed=13)
    translations, rotvecs = motion_of(deltas)
    for i, delta in enumerate(deltas):
        original = random_pose(i)
        perturbed = pt.apply_perturbation(original, delta)
        t_err, r_err = pose_errors(perturbed, original)
        assert t_err == pytest.approx(np.linalg.norm(translations[i]), abs=1e-13)
        assert r_err == pytest.approx(math.degrees(np.linalg.norm(rotvecs[i])), abs=1e-10)


def test_exact_errors_hand_case():
    # One sample with a fixed range: translation exactly 0.15, angle exactly 30 degrees.
    delta = pt.sample_perturbations(1, (0.15, 0.15), (30.0, 30.0), seed=0)[0]
    original = random_pose(99)
    t_err, r_err = pose_errors(geometry.perturb(original, delta), original)
    assert t_err == pytest.approx(0.15, abs=1e-14)
    assert r_err == pytest.approx(30.0, abs=1e-11)
    # rho itself is not 0.15 long: it is V(phi)^-1 applied to the translation.
    assert abs(np.linalg.norm(delta[:3]) - 0.15) > 1e-4


def test_tangent_from_motion_inverts_exp():
    t = np.array([0.1, -0.2, 0.05])
    phi = np.array([0.3, 0.2, -0.4])
    pose = geometry.exp_se3(pt.tangent_from_motion(t, phi))
    np.testing.assert_allclose(pose[:3, 3], t, atol=1e-15)
    np.testing.assert_allclose(pose[:3, :3], geometry.exp_so3(phi), atol=0)


def test_translation_scale_converts_units_and_keeps_angles():
    base = pt.sample_preset("medium", 50, seed=14)
    scaled = pt.sample_preset("medium", 50, seed=14, translation_scale=0.25)
    np.testing.assert_array_equal(scaled[:, 3:], base[:, 3:])
    np.testing.assert_allclose(scaled[:, :3], 0.25 * base[:, :3], rtol=1e-15)
    original = random_pose(1)
    for a, b in zip(base, scaled, strict=True):
        ta, ra = pose_errors(geometry.perturb(original, a), original)
        tb, rb = pose_errors(geometry.perturb(original, b), original)
        assert tb == pytest.approx(0.25 * ta, abs=1e-14)
        assert rb == pytest.approx(ra, abs=1e-10)


def test_presets():
    assert pt.PRESETS["small"].t_range == (0.0, 0.1) and pt.PRESETS["small"].r_range_deg == (0.0, 20.0)
    assert pt.PRESETS["medium"].t_range == (0.1, 0.2) and pt.PRESETS["medium"].r_range_deg == (20.0, 40.0)
    np.testing.assert_array_equal(pt.sample_preset("small", 5, seed=2), pt.sample_perturbations(5, seed=2))
    with pytest.raises(InputError, match="tiny"):
        pt.sample_preset("tiny", 5)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n": -1},
        {"n": 2.5},
        {"n": True},
        {"n": 3, "t_range": (0.2, 0.1)},
        {"n": 3, "t_range": (-0.1, 0.1)},
        {"n": 3, "t_range": (0.0, math.inf)},
        {"n": 3, "t_range": (0.1,)},
        {"n": 3, "r_range_deg": (0.0, 181.0)},
        {"n": 3, "r_range_deg": (math.nan, 10.0)},
        {"n": 3, "translation_scale": 0.0},
    ],
)
def test_invalid_arguments(kwargs):
    with pytest.raises(InputError):
        pt.sample_perturbations(**kwargs)
