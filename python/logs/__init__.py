"""logs: visual localization on a Gaussian-splatting map, fast on an ordinary CPU.

Conventions (the same everywhere in the package):
- Poses are ``a_from_b`` 4x4 float64 matrices; the stored pose is ``cam_from_world`` (world to camera).
- Camera axes are OpenCV's: x right, y down, z forward. Pixel centres sit at +0.5 (COLMAP convention).
- Quaternions are wxyz in every public API.

The public API, imported lazily (``import logs`` stays fast; pycolmap and OpenCV load on first use):
``Gaussians``, ``Camera``, ``render`` (the Rust core), ``build_map`` / ``MapConfig`` (mapping),
``Localizer`` / ``LocalizeConfig`` (localization), ``Map`` / ``MapInfo`` (a map directory), ``load_dataset``,
``read_poses`` / ``write_poses`` (metrics: ``logs.evaluate.evaluate``).
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Gaussians": "logs._core",
    "Camera": "logs._core",
    "render": "logs._core",
    "build_map": "logs.mapping",
    "MapConfig": "logs.mapping",
    "Localizer": "logs.localize",
    "LocalizeConfig": "logs.localize",
    "Map": "logs.mapdir",
    "MapInfo": "logs.mapdir",
    "load_dataset": "logs.datasets",
    "read_poses": "logs.poses",
    "write_poses": "logs.poses",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:  # noqa: ANN401 - the attribute's own type
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'logs' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
