"""A plain folder of images without poses: pycolmap's incremental SfM estimates the poses and the camera first.

`load_unposed(root)` runs SIFT extraction, exhaustive matching and incremental mapping (pycolmap, one shared
camera) into `<root>/.logs_cache/sfm/` unless a model is already there, keeps the largest reconstruction, and
reads it through the COLMAP reader (undistorting to pinhole where the estimated camera has distortion). Poses
are then in COLMAP's arbitrary scale and frame; images COLMAP could not register are left out (and listed in
`Dataset.extra["unregistered"]`). No official split: every 8th image (by name) is a test image.
"""

from __future__ import annotations

from pathlib import Path

import pycolmap

from ..errors import DatasetError
from ..fileio import OutputDir
from ._common import list_images
from .base import Dataset
from .colmap import load_colmap
from .images import IMAGE_SUFFIXES


def load_unposed(root: Path, *, cache_dir: Path | None = None, test_every: int | None = 8) -> Dataset:
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: image folder not found")
    names = [p.name for p in list_images(root)]
    if len(names) < 2:
        raise DatasetError(
            f"{root}: needs at least 2 images ({', '.join(IMAGE_SUFFIXES)}), found {len(names)}"
        )
    cache = Path(cache_dir) if cache_dir is not None else root / ".logs_cache" / "sfm"
    model_dir = cache / "sparse"
    if not (model_dir / "images.bin").is_file():
        output = OutputDir(cache, "sfm-cache", "cache_dir")
        cache.parent.mkdir(parents=True, exist_ok=True)
        work = output.open()
        database = work / "database.db"
        # One thread and a fixed seed: COLMAP's multi-threaded runs register different images from run to run.
        pycolmap.set_random_seed(0)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = 1
        pycolmap.extract_features(
            database,
            root,
            image_names=names,
            camera_mode=pycolmap.CameraMode.SINGLE,
            extraction_options=extraction,
        )
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads = 1
        pycolmap.match_exhaustive(database, matching_options=matching)
        mapping = pycolmap.IncrementalPipelineOptions()
        mapping.num_threads = 1
        mapping.random_seed = 0
        reconstructions = pycolmap.incremental_mapping(database, root, work / "models", options=mapping)
        if not reconstructions:
            raise DatasetError(
                f"{root}: COLMAP could not register the images (too little overlap or texture)"
            )
        best = max(reconstructions.values(), key=lambda r: r.num_reg_images())
        (work / "sparse").mkdir()
        best.write(work / "sparse")
        output.commit()
    dataset = load_colmap(
        cache, model_dir=model_dir, images_dir=root, cache_dir=cache / "undistorted", test_every=test_every
    )
    registered = {f.image_path.name for f in dataset.frames}
    dataset.format = "unposed"
    dataset.extra["unregistered"] = [
        n for n in names if n not in registered and Path(n).stem not in {f.name for f in dataset.frames}
    ]
    return dataset
