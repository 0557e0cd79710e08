"""The Rust extension seen from Python: PLY round trip, render outputs, gradients, errors, threads."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from logs import _core
from logs.errors import InputError, LogsError, MapFormatError


@pytest.fixture(scope="module")
def camera() -> _core.Camera:
    return _core.Camera(120.0, 120.0, 40.0, 30.0, 80, 60)


@pytest.fixture(scope="module")
def room(camera: _core.Camera) -> _core.Gaussians:
    return _core.synthetic_room(15000, 3, camera, np.eye(4), seed=3)


def test_ply_round_trip_keeps_every_array(tmp_path, room):
    path = tmp_path / "gaussians.ply"
    room.save(path)
    back = _core.Gaussians.load(path)
    assert len(back) == len(room) and back.sh_degree == 3
    for name in ("means", "log_scales", "quats", "raw_opacities", "sh"):
        np.testing.assert_array_equal(getattr(back, name), getattr(room, name), err_msg=name)
    assert not [p for p in tmp_path.iterdir() if p.name != "gaussians.ply"], "temporary files left behind"


def test_truncated_ply_raises_map_format_error(tmp_path, room):
    path = tmp_path / "gaussians.ply"
    room.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(MapFormatError, match="gaussians.ply"):
        _core.Gaussians.load(path)
    assert issubclass(MapFormatError, ValueError) and issubclass(MapFormatError, LogsError)


def test_missing_ply_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.ply"):
        _core.Gaussians.load(tmp_path / "nothing.ply")


def test_render_shapes_dtypes_and_value_ranges(camera, room):
    out = _core.render(room, camera, np.eye(4), background=(0.0, 0.0, 1.0))
    assert out.color.shape == (60, 80, 3) and out.color.dtype == np.float32
    assert out.depth.shape == (60, 80) and out.depth.dtype == np.float32
    assert out.occupancy.shape == (60, 80) and out.occupancy.dtype == np.float32
    assert 0.0 <= out.occupancy.min() and out.occupancy.max() <= 1.0
    assert out.occupancy.mean() > 0.9, "the room covers the whole view"
    # Depth is Σ z·α·T: divided by the occupancy it is a depth inside the room (1 to 6 m from the camera).
    mean_depth = out.depth / np.maximum(out.occupancy, 1e-6)
    assert 0.9 < np.median(mean_depth) < 6.5
    # The background enters with the final transmittance only: C(b) - C(0) = b (1 - O).
    black = _core.render(room, camera, np.eye(4), background=(0.0, 0.0, 0.0))
    transmittance = 1.0 - out.occupancy
    np.testing.assert_allclose(out.color - black.color, transmittance[..., None] * [0.0, 0.0, 1.0], atol=2e-6)
    assert transmittance.max() > 1e-3, "some background shows, so the check above is not trivially zero"
    assert out.num_intersections > len(room) // 2


def test_render_images_are_shared_read_only_arrays_that_outlive_the_result(camera, room):
    out = _core.render(room, camera, np.eye(4))
    want = [out.color.copy(), out.depth.copy(), out.occupancy.copy()]
    images = [out.color, out.depth, out.occupancy]
    assert images[0] is out.color, "every access returns the same array, not a copy"
    for image in images:
        assert not image.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            image[0, 0] = 1.0
    del out
    # The arrays own the render's buffers: they stay valid once the result is gone.
    for image, copy in zip(images, want, strict=True):
        np.testing.assert_array_equal(image, copy)
    writable = images[0].copy()
    writable *= 2.0
    np.testing.assert_array_equal(writable, 2.0 * want[0])


def test_backward_shapes_and_pose_only_path(camera, room):
    out = _core.render(room, camera, np.eye(4))
    rng = np.random.default_rng(0)
    v_color = rng.standard_normal((60, 80, 3)).astype(np.float32)
    v_depth = rng.standard_normal((60, 80)).astype(np.float32)
    grads = out.backward(v_color, v_depth=v_depth)
    n = len(room)
    expected = {
        "v_means": (n, 3),
        "v_log_scales": (n, 3),
        "v_quats": (n, 4),
        "v_raw_opacities": (n,),
        "v_sh": (n, 16, 3),
    }
    for name, shape in expected.items():
        assert grads[name].shape == shape and grads[name].dtype == np.float32, name
        assert np.isfinite(grads[name]).all() and np.abs(grads[name]).max() > 0, name
    assert grads["v_pose"].shape == (6,) and grads["v_pose"].dtype == np.float64
    np.testing.assert_array_equal(out.backward_pose(v_color, v_depth=v_depth), grads["v_pose"])


def test_pose_gradient_is_a_descent_direction_of_a_photometric_loss(camera, room):
    """Through the bindings: with L = ½‖C(T) − C(T*)‖², `backward_pose` points where central differences of L
    point (cosine > 0.9) and a step against it lowers L. Per-component precision is proven by the Rust
    finite-difference tests on the f64 reference renderer; differences of f32 renders of thousands of small
    Gaussians also pick up the jumps of the 1/255 alpha cut-off (a few tens of percent here), which the
    gradient of the smooth part rightly leaves out."""
    target = _core.render(room, camera, _small_motion(np.array([0.01, -0.005, 0.0, 0.0, 0.01, 0.0]))).color

    def loss(pose: np.ndarray) -> float:
        return 0.5 * float(np.sum((_core.render(room, camera, pose).color - target) ** 2, dtype=np.float64))

    pose = np.eye(4)
    out = _core.render(room, camera, pose)
    grad = out.backward_pose(out.color - target)
    h = 1e-3
    fd = np.array(
        [
            (loss(_small_motion(h * e) @ pose) - loss(_small_motion(-h * e) @ pose)) / (2 * h)
            for e in np.eye(6)
        ]
    )
    cosine = float(fd @ grad / (np.linalg.norm(fd) * np.linalg.norm(grad)))
    assert cosine > 0.9, (cosine, fd, grad)
    assert loss(_small_motion(-5 * h * grad / np.linalg.norm(grad)) @ pose) < loss(pose)


def _small_motion(delta: np.ndarray) -> np.ndarray:
    """Exp of a twist [ρ; φ] by the matrix exponential of the 4x4 generator (series; |δ| is tiny here)."""
    x = np.zeros((4, 4))
    rho, phi = delta[:3], delta[3:]
    x[:3, :3] = [[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]
    x[:3, 3] = rho
    out, term = np.eye(4), np.eye(4)
    for i in range(1, 12):
        term = term @ x / i
        out = out + term
    return out


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"means": np.zeros((5, 2))}, "means must have shape"),
        ({"sh": np.zeros((5, 5, 3))}, "1, 4, 9 or 16"),
        ({"raw_opacities": np.full(5, np.nan)}, "non-finite"),
        ({"quats": np.zeros((5, 4))}, "zero"),
        ({"log_scales": "not an array"}, "log_scales"),
    ],
)
def test_bad_gaussian_arrays_raise_input_error(kwargs, message):
    arrays = {
        "means": np.zeros((5, 3)),
        "log_scales": np.zeros((5, 3)),
        "quats": np.tile([1.0, 0, 0, 0], (5, 1)),
        "raw_opacities": np.zeros(5),
        "sh": np.zeros((5, 1, 3)),
    }
    arrays.update(kwargs)
    with pytest.raises(InputError, match=message):
        _core.Gaussians(**arrays)


def test_bad_render_inputs_raise_value_errors(camera, room):
    with pytest.raises(InputError, match="cam_from_world"):
        _core.render(room, camera, np.eye(3))
    with pytest.raises(InputError, match="rotation"):
        _core.render(room, camera, np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="focal"):
        _core.Camera(-1.0, 1.0, 0.0, 0.0, 10, 10)
    out = _core.render(room, camera, np.eye(4))
    with pytest.raises(InputError, match="v_color must have shape"):
        out.backward(np.zeros((60, 80)))
    with pytest.raises(InputError, match="non-finite"):
        out.backward(np.full((60, 80, 3), np.inf))


_THREAD_SCRIPT = """
import hashlib, numpy as np
from logs import _core
cam = _core.Camera(200.0, 200.0, 96.0, 64.0, 192, 128)
g = _core.synthetic_room(20000, 3, cam, np.eye(4), seed=5)
out = _core.render(g, cam, np.eye(4))
grads = out.backward(np.random.default_rng(0).standard_normal((128, 192, 3)).astype(np.float32))
h = hashlib.sha256(out.color.tobytes() + out.depth.tobytes())
for k in sorted(grads):
    h.update(grads[k].tobytes())
print(_core.num_threads(), h.hexdigest())
"""


def test_results_do_not_depend_on_thread_count():
    digests = {}
    for threads in (1, 3):
        env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
        run = subprocess.run(
            [sys.executable, "-c", _THREAD_SCRIPT], env=env, capture_output=True, text=True, check=True
        )
        count, digest = run.stdout.split()
        assert int(count) == threads
        digests[threads] = digest
    assert digests[1] == digests[3]


def test_train_config_shows_the_core_defaults_and_rejects_typos():
    config = _core.TrainConfig()
    text = repr(config)
    assert "iterations=30000" in text and "lambda_dssim=0.2" in text and "seed=0" in text, text
    assert (config.iterations, config.densify_every, config.max_gaussians) == (30000, 100, 3_000_000)
    custom = _core.TrainConfig(iterations=7, lambda_depth=0.5, seed=3)
    assert (custom.iterations, custom.lambda_depth, custom.seed) == (7, 0.5, 3)
    assert _core.TrainConfig(**custom.as_dict()) == custom and custom != config
    custom.iterations = 9
    assert custom.iterations == 9
    with pytest.raises(TypeError, match="iteratons"):
        _core.TrainConfig(iteratons=5)  # type: ignore[call-arg]


def test_trainer_reports_steps_and_stops_when_the_callback_says(camera, room):
    color = _core.render(room, camera, np.eye(4)).color
    view = _core.TrainView(camera, np.eye(4), color)
    assert view.depth is None and view.color.shape == (60, 80, 3)
    with pytest.raises(InputError, match="depth must have shape"):
        _core.TrainView(camera, np.eye(4), color, depth=np.ones((10, 10), np.float32))
    config = _core.TrainConfig(iterations=6, densify_from=100, densify_until=100)
    trainer = _core.Trainer(room, [view], config=config, start_iteration=1)
    assert trainer.iteration == 1 and trainer.config == config
    reports = trainer.run(2)
    assert [r.iteration for r in reports] == [2, 3] and all(isinstance(r, _core.StepReport) for r in reports)
    assert reports[0].view == 0 and reports[0].loss > 0 and reports[0].densified is None
    seen: list[int] = []
    reports = trainer.run(10, callback=lambda r: seen.append(r.iteration) or len(seen) < 2)
    assert [r.iteration for r in reports] == seen == [4, 5] and trainer.iteration == 5
    assert len(trainer.run(10)) == 1 and trainer.iteration == trainer.iterations == 6


def test_exposure_compensation_learns_a_darker_views_gain(camera, room):
    # Two views of the same pose, one shown 20 % darker: with exposure compensation the darker view's gain
    # ends below the other's (the mean stays zero); without it there are no exposures.
    color = _core.render(room, camera, np.eye(4)).color
    views = [_core.TrainView(camera, np.eye(4), color), _core.TrainView(camera, np.eye(4), 0.8 * color)]
    plain = _core.Trainer(room, views, config=_core.TrainConfig(iterations=4))
    assert plain.exposures is None
    with pytest.raises(InputError, match="exposure compensation is off"):
        _core.Trainer(room, views, config=_core.TrainConfig(iterations=4), exposures=[(0.0, 0.0)] * 2)
    config = _core.TrainConfig(iterations=60, densify_from=100, densify_until=100, exposure_lr=1e-2)
    with pytest.raises(InputError, match="1 exposures given for 2 training views"):
        _core.Trainer(room, views, config=config, exposures=[(0.0, 0.0)])
    trainer = _core.Trainer(room, views, config=config)
    trainer.run(60)
    (a0, b0), (a1, b1) = trainer.exposures
    render = _core.render(trainer.gaussians, camera, np.eye(4)).color
    shown = [float(np.mean(np.exp(a) * render + b)) for a, b in trainer.exposures]
    assert a1 < a0 and b1 < b0 and shown[1] < shown[0] - 0.05 * float(np.mean(color)), trainer.exposures
    assert abs(a0 + a1) < 1e-5 and abs(b0 + b1) < 1e-5
