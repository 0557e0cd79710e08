"""The multi-view-stereo depth prior through the binding: depth of an analytic textured scene, the all-views
call against sweep-then-filter, input validation, thread-count independence."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from logs import _core
from logs.errors import InputError

WIDTH, HEIGHT, FOCAL = 96, 72, 90.0
# The scene: a slanted textured wall z = 3 + 0.2·x, and a textured square at z = 1.6 in front of it.
OCCLUDER = (-0.45, -0.05, -0.3, 0.1)  # x0, x1, y0, y1


def _texture(s: np.ndarray, t: np.ndarray, seed: int) -> np.ndarray:
    """Bilinear value noise (cells of 4 cm and 12 cm) of surface coordinates."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(s)
    for cell, weight in ((0.04, 0.5), (0.12, 0.4)):
        grid = rng.random((256, 256))
        x, y = s / cell + 128.0, t / cell + 128.0
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = x - x0, y - y0
        corner = [[grid[(y0 + j) % 256, (x0 + i) % 256] for i in (0, 1)] for j in (0, 1)]
        top = corner[0][0] * (1 - fx) + corner[0][1] * fx
        bottom = corner[1][0] * (1 - fx) + corner[1][1] * fx
        out += weight * (top * (1 - fy) + bottom * fy)
    return 0.05 + out


def _cast(origin: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along world rays [N, 3] to the nearest surface, and its grey."""
    # Wall: z − 0.2·x = 3.
    t_wall = (3.0 - origin[2] + 0.2 * origin[0]) / (rays[:, 2] - 0.2 * rays[:, 0])
    p = origin + rays * t_wall[:, None]
    grey = _texture(p[:, 0], p[:, 1], 1)
    t = t_wall
    t_occ = (1.6 - origin[2]) / rays[:, 2]
    q = origin + rays * t_occ[:, None]
    x0, x1, y0, y1 = OCCLUDER
    hit = (q[:, 0] > x0) & (q[:, 0] < x1) & (q[:, 1] > y0) & (q[:, 1] < y1) & (t_occ < t)
    grey = np.where(hit, _texture(q[:, 0], q[:, 1], 2), grey)
    return np.where(hit, t_occ, t), grey


def _render(cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grey [H, W] (2×2 supersampled) and true z-depth [H, W] at the pixel centres."""
    world_from_cam = np.linalg.inv(cam_from_world)
    rot, origin = world_from_cam[:3, :3], world_from_cam[:3, 3]

    def rays(du: float, dv: float) -> np.ndarray:
        u, v = np.meshgrid(np.arange(WIDTH) + du, np.arange(HEIGHT) + dv)
        cam = np.stack([(u - WIDTH / 2) / FOCAL, (v - HEIGHT / 2) / FOCAL, np.ones_like(u)], -1).reshape(
            -1, 3
        )
        return cam @ rot.T  # camera z = 1, so the distance along the ray is the z-depth

    grey = np.mean([_cast(origin, rays(du, dv))[1] for du in (0.25, 0.75) for dv in (0.25, 0.75)], axis=0)
    depth, _ = _cast(origin, rays(0.5, 0.5))
    return grey.reshape(HEIGHT, WIDTH).astype(np.float32), depth.reshape(HEIGHT, WIDTH).astype(np.float32)


def _pose(tx: float, ty: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pose[:3, 3] = [tx, ty, 0.0]
    return pose


@pytest.fixture(scope="module")
def scene() -> dict:
    poses = [_pose(0, 0, 0), _pose(-0.2, 0.03, 0.02), _pose(0.2, -0.05, -0.03), _pose(0.03, 0.18, 0.01)]
    rendered = [_render(p) for p in poses]
    camera = _core.Camera(FOCAL, FOCAL, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT)
    return {
        "poses": poses,
        "greys": [g for g, _ in rendered],
        "depths": [d for _, d in rendered],
        "cameras": [camera] * len(poses),
        "neighbours": [[u for u in range(len(poses)) if u != v] for v in range(len(poses))],
    }


OPTIONS = {"depth_min": 0.8, "depth_max": 8.0, "num_planes": 64}


def _sweep(scene: dict, v: int, image: np.ndarray | None = None, **options: object):
    srcs = scene["neighbours"][v]
    return _core.mvs_depth(
        scene["greys"][v] if image is None else image,
        scene["cameras"][v],
        scene["poses"][v],
        [scene["greys"][u] for u in srcs],
        [scene["cameras"][u] for u in srcs],
        [scene["poses"][u] for u in srcs],
        **(OPTIONS | options),
    )


def _relative_error(depth: np.ndarray, truth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    return np.abs(depth[valid] - truth[valid]) / truth[valid]


def test_mvs_depth_recovers_the_depth_of_a_textured_scene(scene):
    depth, confidence = _sweep(scene, 0)
    assert depth.shape == (HEIGHT, WIDTH) and depth.dtype == np.float32
    assert confidence.shape == (HEIGHT, WIDTH) and confidence.dtype == np.float32
    assert np.array_equal(depth > 0, confidence > 0)
    assert confidence.min() >= 0.0 and confidence.max() <= 1.0
    assert (depth > 0).mean() > 0.6
    err = _relative_error(depth, scene["depths"][0])
    assert np.median(err) < 0.01 and (err < 0.05).mean() > 0.9
    # The border of half a window has no depth.
    assert not depth[:3].any() and not depth[:, -3:].any()


def test_colour_images_are_turned_into_grey(scene):
    grey = scene["greys"][0]
    depth, _ = _sweep(scene, 0)
    depth_rgb, _ = _sweep(scene, 0, image=np.repeat(grey[:, :, None], 3, axis=2))
    both = (depth > 0) & (depth_rgb > 0)
    assert both.sum() > 0.98 * (depth > 0).sum()
    assert np.abs(depth_rgb[both] - depth[both]).max() < 1e-3 * depth.max()


def test_all_views_at_once_equal_sweeps_then_filter_and_the_filter_drops_wrong_pixels(scene):
    swept = [_sweep(scene, v) for v in range(4)]
    filtered = _core.mvs_filter(
        [d for d, _ in swept], [c for _, c in swept], scene["cameras"], scene["poses"], scene["neighbours"]
    )
    all_at_once = _core.mvs_depth_all(
        scene["greys"], scene["cameras"], scene["poses"], scene["neighbours"], **OPTIONS
    )
    assert len(all_at_once) == 4
    wrong_before = wrong_after = 0
    for v in range(4):
        np.testing.assert_array_equal(all_at_once[v][0], filtered[v][0])
        np.testing.assert_array_equal(all_at_once[v][1], filtered[v][1])
        depth, confidence = filtered[v]
        kept = depth > 0
        # The filter only removes pixels (and scales confidences by the agreeing share of neighbours).
        np.testing.assert_array_equal(depth[kept], swept[v][0][kept])
        assert np.all(confidence[kept] <= swept[v][1][kept] + 1e-7)
        assert kept.mean() > 0.5
        wrong_before += int((_relative_error(swept[v][0], scene["depths"][v]) > 0.1).sum())
        wrong_after += int((_relative_error(depth, scene["depths"][v]) > 0.1).sum())
    assert wrong_after < wrong_before / 2, (wrong_before, wrong_after)


def test_bounds_may_differ_per_view(scene):
    args = (scene["greys"], scene["cameras"], scene["poses"], scene["neighbours"])
    per_view = _core.mvs_depth_all(*args, depth_min=[0.8] * 4, depth_max=[8.0, 8.0, 8.0, 8.0], num_planes=64)
    same = _core.mvs_depth_all(*args, **OPTIONS)
    for (a, _), (b, _) in zip(per_view, same, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(InputError, match="depth_min has 3 values for 4 views"):
        _core.mvs_depth_all(*args, depth_min=[0.8] * 3, depth_max=8.0)
    with pytest.raises(InputError, match="view 1"):
        _core.mvs_depth_all(*args, depth_min=[0.8, 9.0, 0.8, 0.8], depth_max=8.0)


def test_bad_inputs_raise_input_errors(scene):
    g, cams, poses = scene["greys"], scene["cameras"], scene["poses"]
    sweep_args = (g[0], cams[0], poses[0], [g[1]], [cams[1]], [poses[1]])

    def sweep(*args: object, **options: object):
        return _core.mvs_depth(*args, **(OPTIONS | options))

    cases = [
        ("is 95x72 but its camera is 96x72", (g[0][:, 1:],) + sweep_args[1:], {}),
        ("depth_min < depth_max", sweep_args, {"depth_min": 5.0, "depth_max": 5.0}),
        ("at least one source", (g[0], cams[0], poses[0], [], [], []), {}),
        ("1 images, 2 cameras", (g[0], cams[0], poses[0], [g[1]], [cams[1], cams[2]], [poses[1]]), {}),
        ("window must be odd", sweep_args, {"window": 6}),
        ("num_planes", sweep_args, {"num_planes": 2}),
        ("not a rotation", (g[0], cams[0], 2 * np.eye(4)) + sweep_args[3:], {}),
        ("ref_cam_from_world", (g[0], cams[0], np.eye(3)) + sweep_args[3:], {}),
        ("non-finite", (np.full_like(g[0], np.nan),) + sweep_args[1:], {}),
        (
            r"shape \[N, N, 3\], got \[72, 96, 4\]",
            (np.zeros((HEIGHT, WIDTH, 4), np.float32),) + sweep_args[1:],
            {},
        ),
        ("4 dimensions", (np.zeros((1, HEIGHT, WIDTH, 3), np.float32),) + sweep_args[1:], {}),
    ]
    for message, args, options in cases:
        with pytest.raises(InputError, match=message):
            sweep(*args, **options)
    assert issubclass(InputError, ValueError)

    for neighbours, message in [
        ([[1], [0], [0], [0, 0]], "twice"),
        ([[0], [0], [0], [0]], "itself"),
        ([[4], [0], [0], [0]], "out of range"),
        ([[1], [], [0], [0]], "no neighbours"),
        ([[1], [0], [0]], "one neighbour list per view"),
    ]:
        with pytest.raises(InputError, match=message):
            _core.mvs_depth_all(g, cams, poses, neighbours, **OPTIONS)
    depth = np.ones((HEIGHT, WIDTH), np.float32)
    with pytest.raises(InputError, match=r"depths\[1\] must have shape"):
        _core.mvs_filter([depth, depth[1:]], [depth, depth], cams[:2], poses[:2], [[1], [0]])
    with pytest.raises(InputError, match="outside"):
        _core.mvs_filter([depth, depth], [depth, 2 * depth], cams[:2], poses[:2], [[1], [0]])
    with pytest.raises(InputError, match="min_consistent_views"):
        _core.mvs_filter(
            [depth, depth], [depth, depth], cams[:2], poses[:2], [[1], [0]], min_consistent_views=0
        )


_THREAD_SCRIPT = """
import hashlib, sys
import numpy as np
sys.path.insert(0, {tests!r})
import test_mvs as t
from logs import _core
poses = [t._pose(0, 0, 0), t._pose(-0.2, 0.03, 0.02), t._pose(0.2, -0.05, -0.03)]
greys = [t._render(p)[0] for p in poses]
cams = [_core.Camera(t.FOCAL, t.FOCAL, t.WIDTH / 2, t.HEIGHT / 2, t.WIDTH, t.HEIGHT)] * 3
out = _core.mvs_depth_all(greys, cams, poses, [[1, 2], [0, 2], [0, 1]], **t.OPTIONS)
h = hashlib.sha256()
for depth, confidence in out:
    h.update(depth.tobytes() + confidence.tobytes())
print(_core.num_threads(), h.hexdigest())
"""


def test_results_do_not_depend_on_thread_count():
    script = _THREAD_SCRIPT.format(tests=os.path.dirname(os.path.abspath(__file__)))
    digests = {}
    for threads in (1, 2):
        env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
        run = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        )
        count, digest = run.stdout.split()
        assert int(count) == threads
        digests[threads] = digest
    assert digests[1] == digests[2]
