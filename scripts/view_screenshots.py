"""Screenshots of `logs view` in headless Chromium (the README's images): the overview, then a query selected.

Usage: ``python scripts/view_screenshots.py MAP_DIR [--poses P] [--diagnostics D] [--gt DATASET --format F]
[--select NAME|worst] [--size 1200x800] --out DIR``

Serves the scene as `logs view` does (in this process, on a free port), opens it in headless Chromium
(tests/headless_chromium.py), closes the software-WebGL notice, waits until the canvas is drawn and writes
``DIR/view.png``; with ``--select`` it selects a query (``worst``: the largest refined error) as a click on
its frustum does and writes ``DIR/view-query.png``. PNGs are palette-quantised to stay small.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from headless_chromium import Chromium  # noqa: E402

from logs.view import server as view_server  # noqa: E402
from logs.view.command import ViewInputs, load_scene  # noqa: E402

CLOSE_NOTICE = """
(() => { const b = document.querySelectorAll('.mantine-Notification-closeButton, button[class*="closeButton"]');
         b.forEach((x) => x.click()); return b.length; })()
"""


def drawn(image: np.ndarray) -> bool:
    h, w = image.shape[:2]
    canvas = image[h // 4 : 3 * h // 4, : w // 2].astype(np.float64)
    return canvas.std() > 20.0


def save(image: np.ndarray, path: Path) -> None:
    Image.fromarray(image).quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(path, optimize=True)
    print(f"wrote {path} ({path.stat().st_size // 1024} KB) at {time.strftime('%H:%M:%S')}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map", type=Path)
    parser.add_argument("--poses", type=Path)
    parser.add_argument("--diagnostics", type=Path)
    parser.add_argument("--gt", type=Path)
    parser.add_argument("--format", dest="gt_format")
    parser.add_argument("--max-splats", type=int)
    parser.add_argument("--select", help="query name, or 'worst'")
    parser.add_argument("--size", default="1200x800")
    parser.add_argument("--settle", type=float, default=5.0, help="seconds to wait after the canvas is drawn")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    args.out.mkdir(parents=True, exist_ok=True)

    inputs = ViewInputs(args.map, args.poses, args.diagnostics, args.gt, args.gt_format)
    scene, map_ = load_scene(inputs, args.max_splats)
    server = view_server.start_server("127.0.0.1", 0)
    try:
        handles = view_server.show_scene(server, scene, map_.gaussians)
        with Chromium(width, height) as browser:
            browser.open(f"http://127.0.0.1:{server.get_port()}/")
            image, ok = browser.wait_for(drawn, timeout=120.0)
            if not ok:
                print("the canvas was not drawn in time", file=sys.stderr)
                return 1
            browser.evaluate(CLOSE_NOTICE)
            time.sleep(args.settle)  # the splats fade in and get sorted
            save(browser.screenshot(), args.out / "view.png")
            if args.select:
                name = args.select
                if name == "worst":
                    placed = [q for q in scene.queries if q.t_err is not None]
                    name = max(placed, key=lambda q: q.t_err).name
                handles.select(name)
                time.sleep(3.0 * args.settle)  # the overlay image travels and a busy page draws late
                save(browser.screenshot(), args.out / "view-query.png")
    finally:
        view_server.stop_server(server)
    return 0


if __name__ == "__main__":
    sys.exit(main())
