"""VLAD retrieval: vocabulary determinism, descriptor normalisation, ranking, the index file."""

from __future__ import annotations

import numpy as np
import pytest

from logs.errors import InputError
from logs.features import Features, save_features
from logs.retrieval import RetrievalConfig, RetrievalIndex, build_retrieval_index, train_vocabulary, vlad


def blob_descriptors(rng: np.random.Generator, centers: np.ndarray, n: int) -> np.ndarray:
    """uint8 SIFT-like descriptors scattered around some of ``centers``."""
    picks = centers[rng.integers(len(centers), size=n)]
    d = np.abs(picks + 0.05 * rng.standard_normal(picks.shape))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.minimum(np.round(512 * d), 255).astype(np.uint8)


def synthetic_features(seed: int = 0, num_images: int = 8) -> dict[str, Features]:
    """Each image draws descriptors from its own 4 of 32 "visual words"."""
    rng = np.random.default_rng(seed)
    words = np.abs(rng.standard_normal((32, 128)))
    out = {}
    for i in range(num_images):
        own = words[rng.permutation(32)[:4]]
        d = blob_descriptors(rng, own, 200)
        out[f"img{i}"] = Features(
            rng.random((200, 2), dtype=np.float32) * 100,
            np.ones(200, np.float32),
            np.zeros(200, np.float32),
            d,
        )
    return out


def test_vocabulary_is_deterministic():
    feats = synthetic_features()
    desc = np.concatenate([f.descriptors for f in feats.values()])
    config = RetrievalConfig(num_clusters=16)
    a, b = train_vocabulary(desc, config), train_vocabulary(desc, config)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (16, 128) and a.dtype == np.float32
    c = train_vocabulary(desc, RetrievalConfig(num_clusters=16, seed=1))
    assert not np.array_equal(a, c)


def test_vlad_is_unit_and_intra_normalised():
    feats = synthetic_features()
    desc = np.concatenate([f.descriptors for f in feats.values()])
    centers = train_vocabulary(desc, RetrievalConfig(num_clusters=16))
    v = vlad(feats["img0"].descriptors, centers)
    assert v.shape == (16 * 128,)
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
    block_norms = np.linalg.norm(v.reshape(16, 128), axis=1)
    used = block_norms > 0
    # intra-normalisation makes every used block the same length
    np.testing.assert_allclose(block_norms[used], block_norms[used][0], rtol=1e-5)
    assert not np.any(vlad(np.zeros((0, 128), np.uint8), centers))


def test_each_mapping_image_retrieves_itself_first(tmp_path):
    feats = synthetic_features()
    save_features(tmp_path / "features.npz", feats)
    index = build_retrieval_index(tmp_path, RetrievalConfig(num_clusters=16))
    loaded = RetrievalIndex.load(tmp_path)
    assert loaded.names == list(feats)
    np.testing.assert_array_equal(loaded.vectors, index.vectors)
    for name, f in feats.items():
        names, scores = loaded.query(f.descriptors[::2], top_k=3)  # half of its own descriptors
        assert names[0] == name
        assert len(names) == 3 and np.all(np.diff(scores) <= 0)
    with pytest.raises(InputError):
        loaded.query(feats["img0"].descriptors, top_k=0)
    with pytest.raises(FileNotFoundError):
        RetrievalIndex.load(tmp_path / "nowhere")
