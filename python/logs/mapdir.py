"""The map directory: what `logs map` writes and `logs localize` / `logs render` read.

Layout (DESIGN.md):
- `gaussians.ply`  the Gaussian map, reference 3DGS PLY layout (any 3DGS viewer opens it)
- `sparse/`        the SfM model with the known poses (COLMAP binary), from `logs.sfm.triangulate`
- `features.npz`   SIFT features of the mapping images (localization matches against them)
- `retrieval.npz`  the global retrieval index over the mapping images
- `map.json`       `MapInfo`: dataset, split, mapping cameras and poses, training settings, quality, timings
- `checkpoint/`    training checkpoints while `logs map` runs (removed when it finishes)
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from logs.datasets.base import Intrinsics
from logs.errors import InputError

GAUSSIANS = "gaussians.ply"
MAP_JSON = "map.json"
MAP_VERSION = 1


def write_json_atomic(path: Path, data: object) -> None:
    """Write JSON through a temp file in the same directory and a rename: never a half-written file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass
class MappingView:
    """One mapping image as stored in map.json."""

    name: str
    intrinsics: Intrinsics
    cam_from_world: list[list[float]]  # 4x4, the given pose
    # 4x4, where the finished map renders this view best (`logs.alignment`); None in maps made without it
    map_cam_from_world: list[list[float]] | None = None

    def pose(self) -> np.ndarray:
        return np.asarray(self.cam_from_world, dtype=np.float64)


@dataclass
class MapInfo:
    dataset_path: str
    dataset_format: str
    dataset_options: dict
    mapping: list[MappingView]
    query_names: list[str]
    training: dict = field(default_factory=dict)  # settings actually used
    quality: dict = field(default_factory=dict)  # e.g. PSNR on the mapping views
    timings: dict = field(default_factory=dict)  # seconds per stage
    stats: dict = field(default_factory=dict)  # Gaussian count, SfM points, ...
    version: int = MAP_VERSION

    def save(self, map_dir: Path) -> None:
        data = asdict(self)
        write_json_atomic(Path(map_dir) / MAP_JSON, data)

    @staticmethod
    def load(map_dir: Path) -> MapInfo:
        path = Path(map_dir) / MAP_JSON
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not a logs map directory (no {MAP_JSON})")
        try:
            data = json.loads(path.read_text())
            version = data.get("version")
            if version != MAP_VERSION:
                raise InputError(f"{path}: map version {version!r}, this logs reads version {MAP_VERSION}")
            mapping = [
                MappingView(
                    v["name"], Intrinsics(**v["intrinsics"]), v["cam_from_world"], v.get("map_cam_from_world")
                )
                for v in data.pop("mapping")
            ]
            return MapInfo(mapping=mapping, **data)
        except (KeyError, TypeError, json.JSONDecodeError) as err:
            raise InputError(f"{path}: malformed map.json ({err})") from err
