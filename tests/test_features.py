"""SIFT extraction conventions, the mutual-NN matcher (against a reference and COLMAP), the feature file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
from blas_threads import blas_threads

from logs import features as features_module
from logs.errors import InputError
from logs.features import (
    Features,
    SiftConfig,
    extract_sift,
    load_features,
    match_mutual_nn,
    save_features,
    single_threaded_blas,
)

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
needs_data = pytest.mark.skipif(
    not (DATA / "frame-000000.color.jpg").exists(), reason=f"7-Scenes redkitchen data not found at {DATA}"
)


def random_descriptor_sets(seed: int, n1: int = 300, n2: int = 400, dtype: type = np.uint8):
    """``desc2`` holds noisy copies of half of ``desc1`` among random distractors."""
    rng = np.random.default_rng(seed)
    d1 = rng.random((n1, 128)) ** 3
    d2 = rng.random((n2, 128)) ** 3
    src = rng.permutation(n1)[: n1 // 2]
    dst = rng.permutation(n2)[: n1 // 2]
    d2[dst] = d1[src] + 0.05 * rng.random((len(src), 128))
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    if dtype == np.uint8:
        return quantize(d1), quantize(d2)
    return d1.astype(np.float32), d2.astype(np.float32)


def quantize(unit: np.ndarray) -> np.ndarray:
    """COLMAP's uint8 descriptors: unit vectors times 512, clipped to 255."""
    return np.minimum(np.round(512 * unit), 255).astype(np.uint8)


def reference_matches(d1: np.ndarray, d2: np.ndarray, ratio: float, max_angle: float) -> set[tuple[int, int]]:
    """Plain-loop version of COLMAP's cross-checked ratio-test matcher (uint8 descriptors scaled by 1/512)."""
    a = d1.astype(np.float64) / 512.0
    b = d2.astype(np.float64) / 512.0
    angles = np.arccos(np.clip(a @ b.T, -1.0, 1.0))

    def one_way(dist: np.ndarray) -> dict[int, int]:
        out = {}
        for i, row in enumerate(dist):
            order = np.argsort(row)
            best, second = row[order[0]], row[order[1]]
            if best <= max_angle and best < ratio * second:
                out[i] = int(order[0])
        return out

    forward, backward = one_way(angles), one_way(angles.T)
    return {(i, j) for i, j in forward.items() if backward.get(j) == i}


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_matcher_is_symmetric_and_mutual(dtype):
    d1, d2 = random_descriptor_sets(1, dtype=dtype)
    m12 = match_mutual_nn(d1, d2)
    m21 = match_mutual_nn(d2, d1)
    assert len(m12) > 100
    assert {tuple(p) for p in m12} == {(j, i) for i, j in m21}
    assert len(np.unique(m12[:, 0])) == len(m12) == len(np.unique(m12[:, 1]))
    assert np.all(np.diff(m12[:, 0]) > 0)
    assert m12.dtype == np.int64 and m12.shape[1] == 2


def test_matcher_equals_reference_loop():
    d1, d2 = random_descriptor_sets(2)
    for ratio, max_angle in [(0.8, 0.7), (0.95, 0.7), (0.8, 0.3)]:
        got = {tuple(p) for p in match_mutual_nn(d1, d2, ratio=ratio, max_angle=max_angle)}
        assert got == reference_matches(d1, d2, ratio, max_angle)


def test_matcher_edge_cases():
    d1, d2 = random_descriptor_sets(3)
    assert match_mutual_nn(d1[:0], d2).shape == (0, 2)
    assert match_mutual_nn(d1, d2[:0]).shape == (0, 2)
    assert match_mutual_nn(d1[:1], d1[:1]).tolist() == [[0, 0]]  # one candidate: no second best, passes
    with pytest.raises(InputError):
        match_mutual_nn(d1[:, :64], d2[:, :64])


def grey(index: int, size: tuple[int, int] = (320, 240)) -> np.ndarray:
    image = cv2.imread(str(DATA / f"frame-{index:06d}.color.jpg"), cv2.IMREAD_GRAYSCALE)
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


@needs_data
def test_matcher_equals_colmap_sift_matcher():
    a, b = grey(0), grey(20)
    fa, fb = extract_sift(a), extract_sift(b)
    options = pycolmap.FeatureMatchingOptions()
    options.use_gpu = False
    options.sift.cpu_brute_force_matcher = True
    matcher = pycolmap.FeatureMatcher.create(options, pycolmap.Device.cpu)
    extractor_options = pycolmap.FeatureExtractionOptions()
    extractor_options.num_threads = 1
    extractor = pycolmap.FeatureExtractor.create(extractor_options, pycolmap.Device.cpu)
    ka, da = extractor.extract_from_float32_array(a)
    kb, db = extractor.extract_from_float32_array(b)
    colmap = {tuple(int(v) for v in p) for p in np.asarray(matcher.match(ka, da, kb, db))}
    ours = {tuple(p) for p in match_mutual_nn(fa.descriptors, fb.descriptors)}
    assert len(ours) > 100
    assert ours == colmap


@needs_data
def test_sift_is_deterministic_and_uses_pixel_centres():
    image = grey(0)
    f1, f2 = extract_sift(image), extract_sift(image.copy())
    assert len(f1) > 300
    for name in ("keypoints", "scales", "orientations", "descriptors"):
        np.testing.assert_array_equal(getattr(f1, name), getattr(f2, name))
    assert f1.descriptors.dtype == np.uint8 and f1.descriptors.shape == (len(f1), 128)
    f_uint8 = extract_sift(np.round(image * 255).astype(np.uint8))
    np.testing.assert_array_equal(f_uint8.keypoints, f1.keypoints)
    # pixel-centre convention: mirroring the image maps x to W - x (it would be W - 1 - x with centres at 0)
    mirrored = extract_sift(np.ascontiguousarray(image[:, ::-1]))
    width = image.shape[1]
    flipped = np.c_[width - mirrored.keypoints[:, 0], mirrored.keypoints[:, 1]]
    dist = np.linalg.norm(f1.keypoints[:, None, :] - flipped[None, :, :], axis=-1).min(axis=1)
    assert np.median(dist) < 1e-3


@needs_data
def test_sift_without_keeping_its_extractor_gives_the_same_features_and_drops_it():
    image = grey(0)
    config = SiftConfig(first_octave=0)
    kept = extract_sift(image, config)
    assert config in features_module._EXTRACTORS
    dropped = extract_sift(image, config, keep_extractor=False)
    assert config not in features_module._EXTRACTORS
    again = extract_sift(image, config, keep_extractor=False)
    for name in ("keypoints", "scales", "orientations", "descriptors"):
        np.testing.assert_array_equal(getattr(dropped, name), getattr(kept, name))
        np.testing.assert_array_equal(getattr(again, name), getattr(kept, name))


def test_sift_on_textureless_and_bad_input():
    assert len(extract_sift(np.full((120, 160), 0.5, np.float32))) == 0
    with pytest.raises(InputError):
        extract_sift(np.zeros((10, 10, 3), np.float32))


def test_feature_file_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    features = {
        "b": Features(
            rng.random((5, 2), dtype=np.float32),
            rng.random(5, dtype=np.float32),
            rng.random(5, dtype=np.float32),
            rng.integers(0, 255, (5, 128), dtype=np.uint8),
        ),
        "empty": Features.empty(),
        "a": Features(
            rng.random((3, 2), dtype=np.float32),
            rng.random(3, dtype=np.float32),
            rng.random(3, dtype=np.float32),
            rng.integers(0, 255, (3, 128), dtype=np.uint8),
        ),
    }
    path = tmp_path / "features.npz"
    save_features(path, features)
    loaded = load_features(path)
    assert list(loaded) == ["b", "empty", "a"]
    for name, f in features.items():
        for attr in ("keypoints", "scales", "orientations", "descriptors"):
            np.testing.assert_array_equal(getattr(loaded[name], attr), getattr(f, attr))
    assert not list(tmp_path.glob(".*tmp"))
    with pytest.raises(FileNotFoundError):
        load_features(tmp_path / "missing.npz")


def test_single_threaded_blas_limits_blas_to_one_thread_and_restores_it():
    before = blas_threads()
    assert before, "numpy's BLAS is not visible to threadpoolctl"
    with single_threaded_blas():
        assert blas_threads() == [1] * len(before)
        d1, d2 = random_descriptor_sets(3)
        assert len(match_mutual_nn(d1, d2)) > 0
    assert blas_threads() == before
