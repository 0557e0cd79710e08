"""The map directory: what `logs map` writes and every other command reads, through one owner, `Map`.

Layout (DESIGN.md):
- `gaussians.ply`  the Gaussian map, reference 3DGS PLY layout (any 3DGS viewer opens it)
- `sparse/`        the SfM model with the known poses (COLMAP binary), from `logs.sfm.triangulate`
- `features.npz`   SIFT features of the mapping images (localization matches against them)
- `retrieval.npz`  the global retrieval index over the mapping images
- `depth_grid.npz` the mapping views' sampled sensor depth and normals (`logs.depth_icp`), in maps made with
                   sensor depth only: what `logs localize --depth` aligns the query's depth to
- `map.json`       `MapInfo`: dataset, split, mapping cameras and poses, training settings, quality, timings
- `.logs-output`   the marker that says `logs map` wrote the folder (`logs.fileio.OutputDir`)
- `checkpoint/`    training checkpoints while `logs map` runs in ``MAP_DIR.partial`` (removed when it finishes)

Contract of `Map`:
- `Map.load(path)` reads and checks ``map.json`` completely (a JSON object of this version; every mapping view
  with a unique name, positive intrinsics and rigid poses; a numeric training downscale >= 1); any problem is a
  `MapFormatError` naming the file and the field. The other parts are read when first asked for
  (`gaussians`, `sparse_model`, `features`, `retrieval`), each checked, a damaged or missing one named;
  `require(*parts)` checks up front that the parts a command needs are there. `Map.parts(path)` opens the SfM
  parts of a folder that has no ``map.json`` (yet).
- `Map.output(path)` is the `OutputDir` a new map is written through: an existing ``path`` is only replaced
  when it is a map directory written by `logs map` (maps from before the marker are recognised by their
  ``map.json``) or an empty folder.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from logs.datasets.base import Intrinsics
from logs.errors import InputError, MapFormatError
from logs.fileio import (
    MAP_BYTES_PER_FILE_BYTE,
    OutputDir,
    check_memory,
    directory_kind,
    read_json,
    write_json,
)
from logs.geometry import check_pose

if TYPE_CHECKING:
    from logs import _core
    from logs.depth_icp import DepthGrid
    from logs.features import Features
    from logs.retrieval import RetrievalIndex
    from logs.sfm import SparseModel

GAUSSIANS = "gaussians.ply"
MAP_JSON = "map.json"
SPARSE = "sparse"
FEATURES = "features.npz"
RETRIEVAL = "retrieval.npz"
DEPTH_GRID = "depth_grid.npz"
PARTS = {
    "gaussians": GAUSSIANS,
    "sparse": SPARSE,
    "features": FEATURES,
    "retrieval": RETRIEVAL,
    "depth_grid": DEPTH_GRID,
}
MAP_VERSION = 1
KIND = "map"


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
        write_json(Path(map_dir) / MAP_JSON, asdict(self))

    @property
    def downscale(self) -> float:
        """The resolution factor the map was trained at (1 when map.json does not say)."""
        return float(self.training.get("downscale", 1.0))

    @staticmethod
    def load(map_dir: Path) -> MapInfo:
        path = Path(map_dir) / MAP_JSON
        if not path.is_file():
            raise FileNotFoundError(f"{map_dir}: not a logs map directory (no {MAP_JSON})")
        return parse_map_info(read_json(path, MAP_JSON), path)


# ----------------------------------------------------------------------------------------------------------
# map.json, checked field by field
# ----------------------------------------------------------------------------------------------------------


def _field(data: dict, key: str, kind: type | tuple[type, ...], where: str) -> object:
    if key not in data:
        raise MapFormatError(f"{where}: missing field {key!r}")
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise MapFormatError(f"{where}: field {key!r} must be {names}, got {type(value).__name__}")
    return value


def _number(value: object, what: str, *, minimum: float | None = None, exclusive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapFormatError(f"{what} must be a finite number, got {value!r}")
    if minimum is not None and (value <= minimum if exclusive else value < minimum):
        raise MapFormatError(f"{what} must be {'>' if exclusive else '>='} {minimum}, got {value!r}")
    return float(value)


def _intrinsics(data: object, where: str) -> Intrinsics:
    if not isinstance(data, dict):
        raise MapFormatError(f"{where}: intrinsics must be an object")
    fx, fy = (
        _number(data.get(k), f"{where}: intrinsics {k}", minimum=0.0, exclusive=True) for k in ("fx", "fy")
    )
    cx, cy = (_number(data.get(k), f"{where}: intrinsics {k}") for k in ("cx", "cy"))
    size = []
    for k in ("width", "height"):
        value = data.get(k)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise MapFormatError(f"{where}: intrinsics {k} must be a positive integer, got {value!r}")
        size.append(value)
    return Intrinsics(fx, fy, cx, cy, size[0], size[1])


def _pose(value: object, what: str) -> list[list[float]]:
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise MapFormatError(f"{what}: not a 4x4 matrix of numbers") from None
    try:
        check_pose(matrix, what)
    except InputError as err:
        raise MapFormatError(str(err)) from None
    return matrix.tolist()


def parse_map_info(data: object, path: Path) -> MapInfo:
    """`MapInfo` from the parsed ``map.json`` at ``path``, every field checked (`MapFormatError` otherwise)."""
    where = str(path)
    if not isinstance(data, dict):
        raise MapFormatError(f"{where}: map.json must be a JSON object, got {type(data).__name__}")
    version = data.get("version")
    if version != MAP_VERSION:
        raise MapFormatError(f"{where}: map version {version!r}, this logs reads version {MAP_VERSION}")
    views = []
    for i, view in enumerate(_field(data, "mapping", list, where)):
        if not isinstance(view, dict):
            raise MapFormatError(f"{where}: mapping view {i} must be an object")
        name = _field(view, "name", str, f"{where}: mapping view {i}")
        at = f"{where}: mapping view {name}"
        given = _pose(_field(view, "cam_from_world", list, at), f"{where}: cam_from_world of {name}")
        optimal = view.get("map_cam_from_world")
        if optimal is not None:
            optimal = _pose(optimal, f"{where}: map_cam_from_world of {name}")
        views.append(MappingView(name, _intrinsics(view.get("intrinsics"), at), given, optimal))
    if not views:
        raise MapFormatError(f"{where}: the map lists no mapping view")
    names = [v.name for v in views]
    if len(set(names)) != len(names):
        raise MapFormatError(f"{where}: two mapping views share a name")
    queries = _field(data, "query_names", list, where)
    if not all(isinstance(n, str) for n in queries):
        raise MapFormatError(f"{where}: query_names must be a list of strings")
    sections = {
        k: _field(data, k, dict, where) if k in data else {}
        for k in ("training", "quality", "timings", "stats")
    }
    if "downscale" in sections["training"]:
        _number(sections["training"]["downscale"], f"{where}: training.downscale", minimum=1.0)
    return MapInfo(
        dataset_path=str(_field(data, "dataset_path", str, where)),
        dataset_format=str(_field(data, "dataset_format", str, where)),
        dataset_options=dict(_field(data, "dataset_options", dict, where)),
        mapping=views,
        query_names=list(queries),
        version=MAP_VERSION,
        **sections,
    )


# ----------------------------------------------------------------------------------------------------------
# The map directory
# ----------------------------------------------------------------------------------------------------------


def is_map_dir(path: str | os.PathLike[str]) -> bool:
    """A folder `logs map` wrote: its marker, or (maps from before markers) a logs ``map.json``."""
    path = Path(path)
    if directory_kind(path) == KIND:
        return True
    try:
        data = read_json(path / MAP_JSON, MAP_JSON)
    except (OSError, InputError):
        return False
    return (
        isinstance(data, dict)
        and data.get("version") == MAP_VERSION
        and isinstance(data.get("mapping"), list)
    )


class Map:
    """A map directory written by `logs map`: the one reader of its parts (see the module docstring)."""

    def __init__(self, path: Path, info: MapInfo | None) -> None:
        self.path = path
        self._info = info

    @property
    def info(self) -> MapInfo:
        if self._info is None:
            raise MapFormatError(f"{self.path}: not a logs map directory (no {MAP_JSON})")
        return self._info

    @staticmethod
    def load(path: str | os.PathLike[str]) -> Map:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"map not found: {path}")
        if not path.is_dir():
            raise InputError(f"{path}: a map is a directory written by `logs map`, this is a file")
        return Map(path, MapInfo.load(path))

    @staticmethod
    def parts(path: str | os.PathLike[str]) -> Map:
        """The SfM parts of a folder (``sparse/``, features, retrieval) without ``map.json``: what
        `logs.sfm.triangulate` and `logs.retrieval.build_retrieval_index` leave in a folder."""
        path = Path(path)
        if not path.is_dir():
            raise FileNotFoundError(f"folder not found: {path}")
        return Map(path, MapInfo.load(path) if (path / MAP_JSON).is_file() else None)

    @staticmethod
    def output(path: str | os.PathLike[str], flag: str = "--out") -> OutputDir:
        return OutputDir(path, KIND, flag, recognise=is_map_dir)

    def part(self, name: str) -> Path:
        return self.path / PARTS[name]

    def require(self, *parts: str) -> Map:
        """Check that the named parts (`PARTS` keys) exist, before any work; returns self."""
        missing = [PARTS[p] for p in parts if not self.part(p).exists()]
        if missing:
            raise MapFormatError(f"{self.path}: the map is incomplete, missing {', '.join(missing)}")
        return self

    @cached_property
    def gaussians(self) -> _core.Gaussians:
        from logs import _core

        path = self.require("gaussians").part("gaussians")
        check_memory(MAP_BYTES_PER_FILE_BYTE * path.stat().st_size, f"loading the map {path}")
        return _core.Gaussians.load(path)

    def sparse_model(self) -> SparseModel:
        from logs.sfm import load_sparse_model

        self.require("sparse")
        try:
            return load_sparse_model(self.path)
        except (RuntimeError, ValueError) as err:  # pycolmap's reader
            raise MapFormatError(f"{self.part('sparse')}: damaged SfM model ({err})") from None

    def features(self) -> dict[str, Features]:
        from logs.features import load_features

        return load_features(self.require("features").part("features"))

    def retrieval(self) -> RetrievalIndex:
        from logs.retrieval import RetrievalIndex

        return RetrievalIndex.load(self.require("retrieval").path)

    def depth_grid(self) -> DepthGrid | None:
        """The mapping views' depth grid (`logs.depth_icp`), or None when the map has none (made without
        sensor depth, or before it existed)."""
        from logs.depth_icp import DepthGrid

        path = self.part("depth_grid")
        return DepthGrid.load(path) if path.exists() else None

    def mapping_names(self) -> list[str]:
        return [v.name for v in self.info.mapping]
