"""Serve a 3D view of a map and its localized queries in the browser (viser): splats, cameras, errors.

Usage: ``python -m logs view (MAP_DIR [--poses POSES.txt] [--diagnostics DIAG.json] [--gt (DATASET --format
F [--query-list FILE] | GT_POSES.txt)] | REPORT_DIR) [--max-splats N] [--host H] [--port P]
[--export FILE.html]``

What it shows:
- the map's Gaussians as splats (SH degree 0 colours); maps of more than ``--max-splats`` (300000) are shown
  through a random subset of that many, and the panel says so (shown / total);
- every mapping camera as a grey frustum with a thumbnail of its image (when the map's dataset is readable);
- every query as a frustum at its final pose (``--poses``, else the diagnostics' ``ok`` poses), coloured by
  its error against ``--gt`` (< 1 cm/1°, < 2 cm/2°, < 5 cm/5°, worse; the legend counts each), its PnP pose
  (``--diagnostics``: purple) and a line from PnP to refined; the failures are listed with their reasons;
- clicking a query frustum (or choosing it in the panel) shows its errors, how far refinement moved it and
  its overlay: the query image and the map rendered at its pose, as in the report.

``REPORT_DIR`` is a folder written by ``logs eval --report DIR --map MAP_DIR``: its ``view.json`` names the
map, poses, diagnostics and ground truth of that evaluation, so the same view reopens. ``--export FILE.html``
writes viser's static export of the 3D scene (one self-contained page that opens without a network or a
server, but without the panel and the clicks) instead of serving.

The URL is printed once the page is served (``--host 127.0.0.1`` by default; ``0.0.0.0`` serves every
interface); Ctrl-C stops the server and exits with 130. viser is an optional extra: ``pip install '.[view]'``;
without it the command says so and exits with 2. The scene is built without viser by
`logs.view.scene.build_scene` (Python API: ``build_scene(logs.Map.load(path), poses=read_poses(p), ...)``),
and `logs.view.server.show_scene` puts it on any ``viser.ViserServer``.
"""

from __future__ import annotations

from logs.view.command import VIEW_JSON, add_arguments, run, view_spec
from logs.view.scene import (
    DEFAULT_ERROR_BINS,
    MAX_SPLATS,
    Frustum,
    LegendEntry,
    QueryView,
    Scene,
    Splats,
    build_scene,
    query_overlay,
)

__all__ = [
    "DEFAULT_ERROR_BINS",
    "MAX_SPLATS",
    "VIEW_JSON",
    "Frustum",
    "LegendEntry",
    "QueryView",
    "Scene",
    "Splats",
    "add_arguments",
    "build_scene",
    "query_overlay",
    "run",
    "view_spec",
]
