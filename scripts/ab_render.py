"""Time the public render / backward API on one PLY with whichever `logs` build is on the path (not a test).

Run it once per build, interleaved, to compare builds side by side (e.g. an older build unpacked into
/tmp/oldpkg and put first with PYTHONPATH):

    for r in 1 2 3; do PYTHONPATH=/tmp/oldpkg python scripts/ab_render.py SCENE.ply 5
                       python scripts/ab_render.py SCENE.ply 5; done

Prints one JSON line: median milliseconds of forward, forward + full backward, forward + pose-only backward
(640x480, fx = fy = 499.2, identity pose), after a warm-up. Uses only API both old and new builds have.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from logs import _core


def median_ms(runs: int, f: Callable[[], object]) -> float:
    f()  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def main() -> None:
    ply, runs = sys.argv[1], int(sys.argv[2])
    gaussians = _core.Gaussians.load(ply)
    camera = _core.Camera(499.2, 499.2, 320.0, 240.0, 640, 480)
    pose = np.eye(4)
    rng = np.random.default_rng(7)
    v_color = rng.uniform(-1, 1, (480, 640, 3)).astype(np.float32)
    v_depth = rng.uniform(-0.1, 0.1, (480, 640)).astype(np.float32)
    result = {
        "forward_ms": median_ms(runs, lambda: _core.render(gaussians, camera, pose)),
        "backward_ms": median_ms(
            runs, lambda: _core.render(gaussians, camera, pose).backward(v_color, v_depth)
        ),
        "pose_backward_ms": median_ms(
            runs, lambda: _core.render(gaussians, camera, pose).backward_pose(v_color, v_depth)
        ),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
