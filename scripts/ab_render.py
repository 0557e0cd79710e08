"""Time the public render / backward API on one PLY with whichever `logs` build is on the path (not a test).

Run it once per build, interleaved, to compare builds side by side (e.g. an older build unpacked into
/tmp/oldpkg and put first with PYTHONPATH):

    for r in 1 2 3; do PYTHONPATH=/tmp/oldpkg python scripts/ab_render.py SCENE.ply 5
                       python scripts/ab_render.py SCENE.ply 5; done

Prints one JSON line: median milliseconds of forward, forward + full backward, forward + pose-only backward
(by default 640x480, fx = fy = 499.2, identity pose), after a warm-up. Uses only API both old and new builds
have. A map seen from a query instead: ``SCENE.ply RUNS WIDTH HEIGHT F CAMERA_TO_WORLD.txt`` (a pinhole camera
of focal length F at the image centre, the pose a 7-Scenes ``frame-*.pose.txt``, its rotation made exactly
orthonormal), e.g. ``MAP/gaussians.ply 10 320 240 292.5 redkitchen/frame-000010.pose.txt``.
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
    width, height, focal, pose = 640, 480, 499.2, np.eye(4)
    if len(sys.argv) == 7:
        width, height, focal = int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
        pose = np.linalg.inv(np.loadtxt(sys.argv[6]))
        u, _, vt = np.linalg.svd(pose[:3, :3])
        pose[:3, :3] = u @ vt
    camera = _core.Camera(focal, focal, width / 2, height / 2, width, height)
    rng = np.random.default_rng(7)
    v_color = rng.uniform(-1, 1, (height, width, 3)).astype(np.float32)
    v_depth = rng.uniform(-0.1, 0.1, (height, width)).astype(np.float32)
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
