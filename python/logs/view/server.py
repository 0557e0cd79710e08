"""The viser adapter: puts a `logs.view.scene.Scene` on a `viser.ViserServer` (the only module importing viser).

- `show_scene(server, scene, gaussians)` adds the splats (``server.scene.add_gaussian_splats``), the mapping
  cameras (grey frustums with a thumbnail of their image), the queries (frustums at their final pose in the
  colour of their error bin, clickable), the PnP poses (purple) and the PnP → refined lines, and the GUI: the
  map and splat counts, the legend, check boxes to hide parts, a query selector with the selected query's
  details and its overlay (query | render at its pose, `logs.report.render_overlay`; clicking a query frustum
  selects it), and the list of failures. Scene nodes are named by index (query names may hold "/").
- `start_server(host, port)` starts a quiet server (viser's banner is not printed) and `stop_server` stops it
  and waits for its thread; `scene_html(scene)` is viser's static export (``server.scene.as_html``) of the 3D
  scene with the legend and counts drawn on the page: one self-contained HTML file, no network needed, but no
  GUI and no clicks (viser's export holds the scene only).
"""

from __future__ import annotations

import contextlib
import html
import io
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import viser

from logs.datasets import load_rgb
from logs.errors import LogsError
from logs.view.scene import SEGMENT_COLOR, Frustum, Scene, query_overlay

THUMBNAIL_WIDTH = 160  # pixels: the images on the mapping frustums
OVERLAY_WIDTH = 320  # pixels per panel of the overlay shown for a selected query
NONE_SELECTED = "(none)"
QUERY_THICKNESS = 2.5  # screen pixels
SELECTED_THICKNESS = 6.0


@dataclass
class ViewHandles:
    """What `show_scene` added, for tests and callers that change the view afterwards."""

    splats: object | None = None
    mapping: list = field(default_factory=list)
    queries: dict[str, object] = field(default_factory=dict)  # query name -> frustum handle
    pnp: list = field(default_factory=list)
    segments: object | None = None
    gui: dict[str, object] = field(default_factory=dict)
    select: Callable[[str], None] | None = None  # select(name): what clicking a query frustum does


def _thumbnail(frustum: Frustum, width: int) -> np.ndarray | None:
    if frustum.image_path is None:
        return None
    try:
        rgb = load_rgb(frustum.image_path)
    except (OSError, LogsError):
        return None
    h, w = rgb.shape[:2]
    size = (width, max(1, round(h * width / w)))
    small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return (np.clip(small, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _add_frustum(
    server: viser.ViserServer,
    node: str,
    frustum: Frustum,
    scale: float,
    thickness: float,
    image: np.ndarray | None = None,
) -> object:
    wxyz, position = frustum.world_pose()
    return server.scene.add_camera_frustum(
        node,
        fov=frustum.fov,
        aspect=frustum.aspect,
        scale=scale,
        thickness=thickness,
        thickness_units="screen",
        color=frustum.color,
        image=image,
        wxyz=wxyz,
        position=position,
    )


def legend_html(scene: Scene) -> str:
    """The legend as HTML: a colour square, the label and the count of each entry."""
    rows = []
    for entry in scene.legend:
        r, g, b = entry.color
        rows.append(
            '<div style="margin:2px 0"><span style="display:inline-block;width:0.9em;height:0.9em;'
            f'background:rgb({r},{g},{b});margin-right:0.5em;vertical-align:middle"></span>'
            f"{html.escape(entry.label)}: {entry.count}</div>"
        )
    return '<div style="font-size:0.85em">' + "".join(rows) + "</div>"


def failures_markdown(scene: Scene) -> str:
    if not scene.failures:
        return "no failures"
    return "\n".join(f"- **{name}**: {reason}" for name, reason in scene.failures)


def show_scene(
    server: viser.ViserServer,
    scene: Scene,
    gaussians: object | None = None,
    *,
    gui: bool = True,
    thumbnail_width: int = THUMBNAIL_WIDTH,
) -> ViewHandles:
    """Add ``scene`` to ``server`` (see the module docstring); ``gaussians`` (the full map) renders the
    overlay of a selected query. Returns the handles."""
    handles = ViewHandles()
    server.scene.set_up_direction(tuple(float(v) for v in scene.up))
    server.initial_camera.up = tuple(float(v) for v in scene.up)
    server.initial_camera.position = tuple(float(v) for v in scene.eye)
    server.initial_camera.look_at = tuple(float(v) for v in scene.look_at)

    s = scene.splats
    handles.splats = server.scene.add_gaussian_splats(
        "/splats", s.centers, s.covariances, s.rgbs, s.opacities
    )
    scale = scene.frustum_scale
    for i, frustum in enumerate(scene.mapping):
        image = _thumbnail(frustum, thumbnail_width)
        handles.mapping.append(_add_frustum(server, f"/mapping/{i:04d}", frustum, scale, 1.0, image))
    for i, frustum in enumerate(scene.pnp_frustums):
        handles.pnp.append(_add_frustum(server, f"/pnp/{i:04d}", frustum, 0.6 * scale, 1.0))
    if len(scene.segments):
        handles.segments = server.scene.add_line_segments(
            "/moves",
            scene.segments.astype(np.float32),
            colors=SEGMENT_COLOR,
            thickness=2.0,
            thickness_units="screen",
        )
    for i, frustum in enumerate(scene.query_frustums):
        node = f"/queries/{i:04d}"
        handles.queries[frustum.name] = _add_frustum(server, node, frustum, scale, QUERY_THICKNESS)
    if gui:
        _add_gui(server, scene, gaussians, handles)
    return handles


def _add_gui(server: viser.ViserServer, scene: Scene, gaussians: object | None, handles: ViewHandles) -> None:
    g = server.gui
    g.configure_theme(control_width="large", show_share_button=False)
    handles.gui["summary"] = g.add_markdown(scene.summary_markdown())
    with g.add_folder("Legend"):
        handles.gui["legend"] = g.add_html(legend_html(scene))
    with g.add_folder("Show"):
        toggles = {
            "splats": ("splats", [handles.splats]),
            "mapping": ("mapping cameras", handles.mapping),
            "pnp": ("PnP poses and lines", [*handles.pnp, handles.segments]),
        }
        for key, (label, nodes) in toggles.items():
            if not any(node is not None for node in nodes):
                continue
            box = g.add_checkbox(label, initial_value=True)
            handles.gui[f"show_{key}"] = box

            def toggle(_: object, nodes: list = nodes, box: object = box) -> None:
                for node in nodes:
                    if node is not None:
                        node.visible = box.value

            box.on_update(toggle)
    names = [q.name for q in scene.queries]
    if names:
        with g.add_folder("Query"):
            dropdown = g.add_dropdown("query", [NONE_SELECTED, *names], initial_value=NONE_SELECTED)
            details = g.add_markdown(
                "Click a query frustum (or choose it above) to see its image and the map "
                "rendered at its pose."
            )
            overlay = g.add_image(np.full((8, 8, 3), 255, np.uint8), visible=False)
        handles.gui.update(query=dropdown, details=details, overlay=overlay)
        lock = threading.Lock()
        selected: list[str] = []

        def highlight(name: str | None) -> None:
            for old in selected:
                handles.queries[old].thickness = QUERY_THICKNESS
            selected.clear()
            if name in handles.queries:
                handles.queries[name].thickness = SELECTED_THICKNESS
                selected.append(name)

        def show(name: str) -> None:
            with lock:  # clicks run on viser's thread pool: one selection at a time
                highlight(None if name == NONE_SELECTED else name)
                if name == NONE_SELECTED:
                    overlay.visible = False
                    return
                text = scene.query(name).markdown()
                image = None
                if gaussians is not None:
                    try:
                        image, notes = query_overlay(gaussians, scene.query(name), OVERLAY_WIDTH)
                    except (OSError, LogsError) as err:
                        notes = [f"no overlay: {err}"]
                    if notes:
                        text += "\n\n" + "\n\n".join(notes)
                details.content = text
                if image is not None:
                    overlay.image = image
                overlay.visible = image is not None

        dropdown.on_update(lambda _: show(dropdown.value))

        def select(name: str) -> None:
            if dropdown.value == name:
                show(name)
            else:
                dropdown.value = name  # fires on_update -> show

        handles.select = select
        for name, handle in handles.queries.items():
            handle.on_click(lambda _, name=name: select(name))
    with g.add_folder(f"Failures ({len(scene.failures)})", expand_by_default=bool(scene.failures)):
        handles.gui["failures"] = g.add_markdown(failures_markdown(scene))
    if scene.notes:
        with g.add_folder("Notes"):
            g.add_markdown("\n".join(f"- {n}" for n in scene.notes))


# ----------------------------------------------------------------------------------------------------------
# Server life and static export
# ----------------------------------------------------------------------------------------------------------


def start_server(host: str = "127.0.0.1", port: int = 8080, label: str = "logs view") -> viser.ViserServer:
    """A viser server on ``host:port`` (the next free port when it is taken; 0 = any), banner suppressed."""
    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=port, label=label, verbose=False)


def stop_server(server: viser.ViserServer) -> None:
    """Stop the server and wait for its thread (viser's "Server stopped" line is not printed)."""
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def scene_html(scene: Scene) -> str:
    """A self-contained HTML page of the 3D scene (viser's static export) with the legend on top."""
    server = start_server(port=0)
    try:
        show_scene(server, scene, gui=False)
        page = server.scene.as_html()
    finally:
        stop_server(server)
    box = (
        '<div style="position:fixed;left:12px;bottom:12px;z-index:10;background:rgba(255,255,255,0.9);'
        'padding:8px 12px;border-radius:6px;font-family:sans-serif;font-size:14px;max-width:40%">'
        f"<div><b>{html.escape(scene.title)}</b>: {scene.splats.count:,} of {scene.splats.total:,} splats, "
        f"{len(scene.mapping)} mapping views, {len(scene.query_frustums)} of {len(scene.queries)} queries "
        f"placed, {len(scene.failures)} failed</div>{legend_html(scene)}</div>"
    )
    end = page.rindex("</body>")
    return page[:end] + box + page[end:]


__all__ = [
    "ViewHandles",
    "failures_markdown",
    "legend_html",
    "scene_html",
    "show_scene",
    "start_server",
    "stop_server",
]
