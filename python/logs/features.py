"""Local features: SIFT extraction, mutual-nearest-neighbour matching, and the map's feature file.

Contract:
- `extract_sift(image)` runs COLMAP's CPU SIFT (through pycolmap) on one grey image, ``[H, W]`` float in
  ``[0, 1]`` or uint8. It returns `Features`: ``keypoints`` ``[N, 2]`` float32 in COLMAP's pixel convention
  (the centre of the top-left pixel is ``(0.5, 0.5)``; pycolmap already returns them so, no shift is added),
  ``scales`` and ``orientations`` ``[N]`` float32, ``descriptors`` ``[N, 128]`` uint8 (COLMAP's quantised
  RootSIFT: unit-L2 float descriptors times 512, clipped to 255). Extraction is single-threaded per image and
  fully deterministic: the same image gives the same features in the same order. The extractor and its scale
  space are kept for the next call unless ``keep_extractor=False``.
- `match_mutual_nn(desc1, desc2)` matches two descriptor sets as COLMAP's SIFT matcher does (angles between
  unit descriptors; best angle below ``max_angle`` and below ``ratio`` times the second best, in both
  directions; mutual nearest neighbours only) with one BLAS matrix product. Returns ``[M, 2]`` int64 index
  pairs ``(i1, i2)`` sorted by ``i1``. Swapping the inputs gives the same pairs swapped.
- `single_threaded_blas()` is a context in which that product (numpy's BLAS) runs on one thread; the query
  path matches in it, and `logs.localize` runs each whole query in it (see its docstring).
- `save_features(path, features)` writes ``{name: Features}`` to one ``.npz`` atomically (temp + rename);
  `load_features(path)` reads it back in the same name order.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
from threadpoolctl import ThreadpoolController

from .datasets.images import decode_image
from .errors import InputError, MapFormatError
from .fileio import atomic_path, read_npz


@dataclass(frozen=True)
class SiftConfig:
    """SIFT extraction settings (COLMAP's defaults)."""

    max_num_features: int = 8192
    first_octave: int = -1  # -1: upsample the image once, finer keypoints
    num_octaves: int = 4
    peak_threshold: float = 0.02 / 3.0
    edge_threshold: float = 10.0


@dataclass(frozen=True)
class Features:
    """SIFT features of one image (see the module docstring for conventions)."""

    keypoints: np.ndarray  # [N, 2] float32, pixel centres at +0.5
    scales: np.ndarray  # [N] float32, pixels
    orientations: np.ndarray  # [N] float32, radians
    descriptors: np.ndarray  # [N, 128] uint8

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    @staticmethod
    def empty() -> Features:
        return Features(
            np.zeros((0, 2), np.float32),
            np.zeros(0, np.float32),
            np.zeros(0, np.float32),
            np.zeros((0, 128), np.uint8),
        )


_EXTRACTORS: dict[SiftConfig, pycolmap.FeatureExtractor] = {}


def _extractor(config: SiftConfig) -> pycolmap.FeatureExtractor:
    if config not in _EXTRACTORS:
        options = pycolmap.FeatureExtractionOptions()
        options.num_threads = 1
        options.max_image_size = -1  # never resize: keypoints stay in the caller's pixel frame
        options.sift.max_num_features = config.max_num_features
        options.sift.first_octave = config.first_octave
        options.sift.num_octaves = config.num_octaves
        options.sift.peak_threshold = config.peak_threshold
        options.sift.edge_threshold = config.edge_threshold
        with colmap_log_level(False):
            _EXTRACTORS[config] = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu)
    return _EXTRACTORS[config]


@contextlib.contextmanager
def colmap_log_level(verbose: bool) -> Iterator[None]:
    """Inside the block, COLMAP logs errors only (INFO and WARNING too when ``verbose``)."""
    previous = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = previous if verbose else 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


def read_grey(path: str | os.PathLike[str]) -> np.ndarray:
    """An image file as a grey ``[H, W]`` float32 array in ``[0, 1]`` (Rec. 601 weights)."""
    return decode_image(Path(path), "grey").astype(np.float32) / 255.0


def extract_sift(
    image: np.ndarray, config: SiftConfig | None = None, keep_extractor: bool = True
) -> Features:
    """SIFT features of a grey image ``[H, W]`` (float in [0, 1] or uint8).

    The extractor of each config is kept for the next call, and with it VLFeat's scale space for the last
    image size (27 MB at 640x480 and ``first_octave=0``, about four times that upsampled).
    ``keep_extractor=False`` drops it after this call: for a caller whose next work needs the memory more
    than the time the next call then spends faulting a new scale space in (about 13 ms at 640x480; a query,
    before its refinement)."""
    image = np.asarray(image)
    if image.ndim != 2:
        raise InputError(f"extract_sift expects a grey [H, W] image, got shape {image.shape}")
    if image.dtype == np.uint8:
        grey = image.astype(np.float32) / 255.0
    else:
        grey = image.astype(np.float32)
    grey = np.ascontiguousarray(grey)
    config = config or SiftConfig()
    keypoints, descriptors = _extractor(config).extract_from_float32_array(grey)
    if not keep_extractor:
        _EXTRACTORS.pop(config, None)
    kp = np.asarray(pycolmap.keypoints_to_matrix(keypoints), dtype=np.float32).reshape(-1, 4)
    desc = np.asarray(descriptors.data, dtype=np.uint8).reshape(-1, 128)
    if kp.shape[0] == 0:
        return Features.empty()
    return Features(
        keypoints=np.ascontiguousarray(kp[:, :2]),
        scales=np.ascontiguousarray(kp[:, 2]),
        orientations=np.ascontiguousarray(kp[:, 3]),
        descriptors=np.ascontiguousarray(desc),
    )


def normalize_descriptors(descriptors: np.ndarray) -> np.ndarray:
    """``[N, 128]`` descriptors (uint8 or float) as unit-L2 float32 rows (zero rows stay zero)."""
    d = np.asarray(descriptors, dtype=np.float32)
    if d.ndim != 2 or d.shape[1] != 128:
        raise InputError(f"descriptors must have shape [N, 128], got {d.shape}")
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(norms, 1e-12)


def match_mutual_nn(
    desc1: np.ndarray,
    desc2: np.ndarray,
    ratio: float = 0.8,
    max_angle: float = 0.7,
) -> np.ndarray:
    """Mutual-nearest-neighbour matches ``[M, 2]`` (int64) between two ``[N, 128]`` descriptor sets.

    Distances are angles ``acos(d1 . d2)`` (COLMAP's SIFT matcher); a match must be each other's nearest
    neighbour, with angle at most ``max_angle`` (radians) and below ``ratio`` times the second-best angle, in
    both directions. uint8 descriptors are scaled by 1/512 exactly as COLMAP does (so the matches are
    COLMAP's); float descriptors are normalised to unit length.
    """
    n1, n2 = len(desc1), len(desc2)
    if n1 == 0 or n2 == 0:
        return np.zeros((0, 2), np.int64)
    sims = _as_unit(desc1) @ _as_unit(desc2).T  # [N1, N2] cosines
    best12, ok12 = _best_with_ratio(sims, 1, ratio, max_angle)
    best21, ok21 = _best_with_ratio(sims, 0, ratio, max_angle)
    rows = np.flatnonzero(ok12)
    cols = best12[rows]
    mutual = ok21[cols] & (best21[cols] == rows)
    return np.stack([rows[mutual], cols[mutual]], axis=1).astype(np.int64)


@functools.cache
def _blas_controller() -> ThreadpoolController:
    return ThreadpoolController()


def single_threaded_blas() -> contextlib.AbstractContextManager[Any]:
    """A context in which numpy's BLAS uses one thread.

    After a multi-threaded product, OpenBLAS's worker threads keep spinning for a while, waiting for the next
    one. On a small machine they then take a core from the refinement that follows the query's matching
    (2 cores: Gauss-Newton per query 0.50 -> 0.47 s on the 50-frame redkitchen map), while one query's
    products are small enough for one thread (its matching 24 -> 29 ms). Mapping matches many large pairs and
    keeps every thread.
    """
    return _blas_controller().limit(limits=1, user_api="blas")


def _as_unit(descriptors: np.ndarray) -> np.ndarray:
    d = np.asarray(descriptors)
    if d.ndim != 2 or d.shape[1] != 128:
        raise InputError(f"descriptors must have shape [N, 128], got {d.shape}")
    if d.dtype == np.uint8:
        return d.astype(np.float32) * np.float32(1.0 / 512.0)
    return normalize_descriptors(d)


def _best_with_ratio(
    sims: np.ndarray, axis: int, ratio: float, max_angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """Along ``axis`` of the cosine matrix: the best index per line and whether it passes both tests.

    ``sims`` is modified temporarily (the best entries are masked to find the second best) and restored.
    """
    n_other = sims.shape[axis]
    best = np.argmax(sims, axis=axis)
    lines = np.arange(sims.shape[1 - axis])
    index = (lines, best) if axis == 1 else (best, lines)
    best_sim = sims[index].copy()
    if n_other > 1:
        sims[index] = -np.inf
        second_sim = sims.max(axis=axis)
        sims[index] = best_sim
    else:
        second_sim = np.full(best_sim.shape, -1.0, dtype=sims.dtype)
    best_angle = np.arccos(np.clip(best_sim, -1.0, 1.0))
    second_angle = np.arccos(np.clip(second_sim, -1.0, 1.0))
    ok = (best_angle <= max_angle) & (best_angle < ratio * second_angle)
    return best, ok


def save_features(path: str | os.PathLike[str], features: Mapping[str, Features]) -> None:
    """Write ``{name: Features}`` to one ``.npz`` file atomically (names kept in the given order)."""
    path = Path(path)
    names = list(features)
    counts = np.array([len(features[n]) for n in names], dtype=np.int64)

    def cat(attr: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        parts = [getattr(features[n], attr) for n in names]
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)

    arrays = {
        "names": np.array(names, dtype=str),
        "counts": counts,
        "keypoints": cat("keypoints", (0, 2), np.float32),
        "scales": cat("scales", (0,), np.float32),
        "orientations": cat("orientations", (0,), np.float32),
        "descriptors": cat("descriptors", (0, 128), np.uint8),
    }
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        np.savez(f, **arrays)


def load_features(path: str | os.PathLike[str]) -> dict[str, Features]:
    """Read a feature file written by `save_features`; a damaged one raises `MapFormatError` naming it."""
    keys = ("names", "counts", "keypoints", "scales", "orientations", "descriptors")
    arrays = read_npz(path, keys, "feature file")
    names, counts = arrays["names"], arrays["counts"]
    kp, sc, ori, desc = (arrays[k] for k in ("keypoints", "scales", "orientations", "descriptors"))
    total = len(kp)
    problems = [
        (names.ndim != 1 or names.dtype.kind != "U", "names must be a list of strings"),
        (len(set(names.tolist())) != len(names), "two images share a name"),
        (counts.shape != names.shape or counts.dtype.kind not in "iu" or (counts < 0).any(), "bad counts"),
        (int(counts.sum()) != total, f"counts add up to {int(counts.sum())}, there are {total} keypoints"),
        (kp.shape != (total, 2) or not np.isfinite(kp).all(), "keypoints must be finite [N, 2]"),
        (sc.shape != (total,) or ori.shape != (total,), "scales and orientations must be [N]"),
        (desc.shape != (total, 128) or desc.dtype != np.uint8, "descriptors must be uint8 [N, 128]"),
    ]
    for bad, problem in problems:
        if bad:
            raise MapFormatError(f"{path}: damaged feature file ({problem})")
    offsets = np.concatenate([[0], np.cumsum(counts)])
    out: dict[str, Features] = {}
    for i, name in enumerate(names.tolist()):
        s = slice(int(offsets[i]), int(offsets[i + 1]))
        out[name] = Features(
            kp[s].astype(np.float32), sc[s].astype(np.float32), ori[s].astype(np.float32), desc[s]
        )
    return out
