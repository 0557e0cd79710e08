"""Global image retrieval from the map's own SIFT descriptors: VLAD on a small k-means vocabulary.

Contract:
- `train_vocabulary(descriptors, config)` runs k-means (k-means++ seeding, Lloyd iterations, fixed seed:
  deterministic) on at most ``config.max_training_descriptors`` unit-normalised SIFT descriptors of the
  mapping images and returns the ``[K, 128]`` float32 centres.
- `vlad(descriptors, centers)` is the VLAD vector ``[K * 128]`` float32 of one image: per centre, the sum of
  the residuals of the descriptors assigned to it (hard assignment, unit-normalised descriptors), each
  centre's block L2-normalised (intra-normalisation), then the whole vector L2-normalised. No PCA. An image
  without descriptors gives the zero vector.
- `RetrievalIndex` holds the vocabulary, the mapping image names and their VLAD vectors; `query` ranks the
  mapping images by cosine similarity (dot product of unit vectors), best first, ties by image order.
- `build_retrieval_index(map_dir)` trains on ``map_dir/features.npz`` and writes ``map_dir/retrieval.npz``
  atomically; `RetrievalIndex.load(map_dir)` reads it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, MapFormatError
from .features import Features, load_features, normalize_descriptors
from .fileio import atomic_path, read_npz
from .mapdir import FEATURES, RETRIEVAL


@dataclass(frozen=True)
class RetrievalConfig:
    """Vocabulary training settings."""

    num_clusters: int = 64
    max_training_descriptors: int = 50_000
    iterations: int = 25
    seed: int = 0


@dataclass
class RetrievalIndex:
    """VLAD vectors of the mapping images and the vocabulary that produced them."""

    names: list[str]
    centers: np.ndarray  # [K, 128] float32, the k-means vocabulary
    vectors: np.ndarray  # [N, K * 128] float32, unit VLAD vector per mapping image (zero if no features)

    def describe(self, descriptors: np.ndarray) -> np.ndarray:
        """The VLAD vector ``[K * 128]`` of one image's descriptors ``[M, 128]``."""
        return vlad(descriptors, self.centers)

    def query(self, descriptors: np.ndarray, top_k: int) -> tuple[list[str], np.ndarray]:
        """The ``top_k`` mapping images most similar to a query (names, cosine scores), best first."""
        if top_k < 1:
            raise InputError(f"top_k must be at least 1, got {top_k}")
        scores = self.vectors @ self.describe(descriptors)
        order = np.argsort(-scores, kind="stable")[:top_k]
        return [self.names[i] for i in order], scores[order]

    def save(self, map_dir: str | os.PathLike[str]) -> Path:
        """Write ``map_dir/retrieval.npz`` atomically; returns its path."""
        path = Path(map_dir) / RETRIEVAL
        with atomic_path(path) as tmp, tmp.open("wb") as f:
            np.savez(f, names=np.array(self.names, dtype=str), centers=self.centers, vectors=self.vectors)
        return path

    @staticmethod
    def load(map_dir: str | os.PathLike[str]) -> RetrievalIndex:
        """Read ``map_dir/retrieval.npz``."""
        path = Path(map_dir) / RETRIEVAL
        arrays = read_npz(path, ("names", "centers", "vectors"), "retrieval index")
        names, centers, vectors = arrays["names"], arrays["centers"], arrays["vectors"]
        k = len(centers)
        if (
            names.ndim != 1
            or names.dtype.kind != "U"
            or centers.ndim != 2
            or centers.shape[1:] != (128,)
            or vectors.shape != (len(names), k * 128)
            or not (np.isfinite(centers).all() and np.isfinite(vectors).all())
        ):
            raise MapFormatError(
                f"{path}: damaged retrieval index (names {names.shape}, centers {centers.shape}, "
                f"vectors {vectors.shape})"
            )
        return RetrievalIndex(
            names=[str(n) for n in names],
            centers=centers.astype(np.float32),
            vectors=vectors.astype(np.float32),
        )


def build_retrieval_index(
    map_dir: str | os.PathLike[str],
    config: RetrievalConfig | None = None,
    features: Mapping[str, Features] | None = None,
) -> RetrievalIndex:
    """Train the vocabulary on the mapping features, describe every mapping image, save the index."""
    config = config or RetrievalConfig()
    if features is None:
        features = load_features(Path(map_dir) / FEATURES)
    names = list(features)
    if not names:
        raise InputError("no mapping images to index")
    all_desc = [features[n].descriptors for n in names]
    centers = train_vocabulary(np.concatenate(all_desc), config)
    vectors = np.stack([vlad(d, centers) for d in all_desc]).astype(np.float32)
    index = RetrievalIndex(names=names, centers=centers, vectors=vectors)
    index.save(map_dir)
    return index


def train_vocabulary(descriptors: np.ndarray, config: RetrievalConfig | None = None) -> np.ndarray:
    """k-means centres ``[K, 128]`` float32 of SIFT descriptors (see the module docstring)."""
    config = config or RetrievalConfig()
    rng = np.random.default_rng(config.seed)
    x = normalize_descriptors(descriptors)
    if len(x) > config.max_training_descriptors:
        x = x[np.sort(rng.choice(len(x), config.max_training_descriptors, replace=False))]
    k = min(config.num_clusters, len(x))
    if k < 1:
        raise InputError("no descriptors to train a vocabulary on")
    centers = _kmeans_pp_init(x, k, rng)
    sq_norms = np.sum(x * x, axis=1)
    for _ in range(config.iterations):
        assign = _nearest(x, centers)
        new, counts = _sum_by_label(x, assign, k)
        empty = counts == 0
        new[~empty] /= counts[~empty, None]
        if np.any(empty):  # re-seed empty clusters at the points farthest from their centre
            dist = sq_norms - 2.0 * np.sum(x * centers[assign], axis=1) + np.sum(centers[assign] ** 2, axis=1)
            far = np.argsort(-dist, kind="stable")[: int(empty.sum())]
            new[empty] = x[far]
        if np.allclose(new, centers, atol=1e-6):
            centers = new
            break
        centers = new
    return centers.astype(np.float32)


def vlad(descriptors: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Intra-normalised, L2-normalised VLAD ``[K * 128]`` float32 of descriptors ``[M, 128]``."""
    k, dim = centers.shape
    if len(descriptors) == 0:
        return np.zeros(k * dim, np.float32)
    x = normalize_descriptors(descriptors)
    assign = _nearest(x, centers)
    out, _ = _sum_by_label(x - centers[assign], assign, k)
    norms = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(norms > 1e-12, out / np.maximum(norms, 1e-12), 0.0)
    total = float(np.linalg.norm(out))
    return (out / total if total > 0.0 else out).reshape(-1).astype(np.float32)


def _sum_by_label(x: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per label ``0..k-1``: the sum of the rows of ``x`` with that label ``[k, D]`` and their count ``[k]``."""
    counts = np.bincount(labels, minlength=k)
    sums = np.zeros((k, x.shape[1]), np.float32)
    order = np.argsort(labels, kind="stable")
    present = np.flatnonzero(counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[present]
    sums[present] = np.add.reduceat(x[order], starts, axis=0)
    return sums, counts


def _nearest(x: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the nearest centre (Euclidean) of every row of ``x``."""
    return np.argmin(np.sum(centers * centers, axis=1)[None, :] - 2.0 * (x @ centers.T), axis=1)


def _kmeans_pp_init(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding (D^2 sampling) of ``k`` centres among the rows of ``x``."""
    sq_norms = np.sum(x * x, axis=1).astype(np.float64)
    centers = np.empty((k, x.shape[1]), np.float32)
    centers[0] = x[rng.integers(len(x))]
    d2 = np.maximum(sq_norms - 2.0 * (x @ centers[0]) + float(centers[0] @ centers[0]), 0.0)
    for i in range(1, k):
        total = float(d2.sum())
        j = int(rng.choice(len(x), p=d2 / total)) if total > 0.0 else int(rng.integers(len(x)))
        centers[i] = x[j]
        d2 = np.minimum(
            d2, np.maximum(sq_norms - 2.0 * (x @ centers[i]) + float(centers[i] @ centers[i]), 0.0)
        )
    return centers
