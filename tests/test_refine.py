"""Pose refinement through the bindings: `refine_pose` recovers a perturbed pose on the synthetic room with both
optimisers, reports what it did, and rejects bad input; `pose_jacobian` agrees with `backward_pose`.

The room is 80×60 pixels (f = 70) with 20k Gaussians (95 % of the pixels above the 0.99 occupancy of the mask),
so each call takes a fraction of a second. The Rust tests hold the optimisers to the tight numbers; these check
the binding end to end with the same kind of bars (Gauss-Newton: 1 mm / 0.02°, converging to micrometres on
this noise-free query; Adam, lr 1e-3 as the paper, from 1 cm / 0.5° in 100 iterations, 5 mm / 0.1° — it moves
about 1 mm per step, and 50 iterations leave 6 mm here).
"""

from __future__ import annotations

import copy
import json
import math
import pickle

import numpy as np
import pytest

from logs import _core
from logs.errors import InputError
from logs.geometry import camera_center, perturb, rotation_angle

TRUTH = perturb(np.eye(4), np.array([0.1, -0.05, 0.2, 0.05, 0.1, -0.03]))


@pytest.fixture(scope="module")
def camera() -> _core.Camera:
    return _core.Camera(70.0, 70.0, 40.0, 30.0, 80, 60)


@pytest.fixture(scope="module")
def room(camera: _core.Camera) -> _core.Gaussians:
    return _core.synthetic_room(20000, 3, camera, TRUTH, seed=7)


@pytest.fixture(scope="module")
def query(camera, room) -> np.ndarray:
    return _core.render(room, camera, TRUTH).color


def _start(cm: float, deg: float) -> np.ndarray:
    t, r = cm / 100.0, math.radians(deg)
    return perturb(TRUTH, np.array([0.6 * t, -0.48 * t, 0.64 * t, 0.48 * r, -0.6 * r, 0.64 * r]))


def _errors(pose: np.ndarray) -> tuple[float, float]:
    dt = float(np.linalg.norm(camera_center(pose) - camera_center(TRUTH)))
    return dt, math.degrees(rotation_angle(pose[:3, :3] @ TRUTH[:3, :3].T))


def test_gauss_newton_recovers_the_pose(camera, room, query):
    init = _start(3.0, 1.5)
    out = _core.refine_pose(room, camera, query, init, options=_core.RefineOptions(optimizer="gauss-newton"))
    dt, dr = _errors(out.cam_from_world)
    assert dt < 1e-3 and dr < 0.02, (dt, dr, out.status, out.iterations)
    assert out.accepted and out.final_cost < 0.1 * out.initial_cost
    assert out.status in ("converged", "max_iterations") and 0 < out.iterations <= 20
    assert out.cam_from_world.shape == (4, 4) and out.cam_from_world.dtype == np.float64
    cov = out.covariance
    assert cov is not None
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert len(out.history) == out.iterations
    assert isinstance(out.history[0], _core.IterationRecord)
    assert out.history[0].level == 1 and out.history[-1].level == 0
    assert out.mask_pixels > 0 and out.seconds > 0
    record = out.as_dict()
    assert "pose" not in record  # one key per field (no duplicate "pose")
    assert set(record["history"][0]) == {"level", "cost", "step_norm", "accepted", "damping"}
    np.testing.assert_array_equal(record["cam_from_world"], out.cam_from_world)
    assert record["history"][0]["cost"] == out.history[0].cost and record["status"] == out.status


def test_adam_recovers_the_pose_and_brightness_with_gauss_newton(camera, room, query):
    adam = _core.RefineOptions(optimizer=_core.Optimizer.ADAM, max_iterations=100)
    out = _core.refine_pose(room, camera, query, _start(1.0, 0.5), options=adam)
    dt, dr = _errors(out.cam_from_world)
    assert dt < 5e-3 and dr < 0.1, (dt, dr)
    assert out.accepted and out.covariance is None
    assert all(h.damping == 1e-3 for h in out.history)

    darker = (math.exp(-0.2) * query + 0.05).astype(np.float32)
    out = _core.refine_pose(room, camera, darker, _start(3.0, 1.5))
    dt, dr = _errors(out.cam_from_world)
    assert dt < 1e-3 and dr < 0.02, (dt, dr)
    assert abs(out.a + 0.2) < 2e-3 and abs(out.b - 0.05) < 2e-3, (out.a, out.b)


def test_depth_and_keypoints_are_used(camera, room, query):
    render = _core.render(room, camera, TRUTH)
    depth = render.depth / np.maximum(render.occupancy, 1e-6)
    keypoints = np.array([[x, y] for x in range(5, 80, 10) for y in range(5, 60, 10)], dtype=np.float32)
    out = _core.refine_pose(
        room,
        camera,
        query,
        _start(3.0, 1.5),
        query_depth=depth,
        keypoints=keypoints,
        options=_core.RefineOptions(gradient_mask="none", feature_radius=3, pyramid_levels=1),
    )
    dt, dr = _errors(out.cam_from_world)
    assert dt < 1e-3 and dr < 0.02, (dt, dr)
    assert 0 < out.mask_pixels <= len(keypoints) * 49


def test_empty_mask_keeps_the_initial_pose(camera, room):
    init = _start(1.0, 0.5)
    flat = np.full((60, 80, 3), 0.4, dtype=np.float32)
    out = _core.refine_pose(room, camera, flat, init)
    assert out.status == "empty_mask" and not out.accepted and out.iterations == 0
    np.testing.assert_array_equal(out.cam_from_world, init)
    assert math.isnan(out.initial_cost) and out.covariance is None


def test_pose_jacobian_is_the_transpose_of_backward_pose(camera, room):
    jac = _core.pose_jacobian(room, camera, TRUTH, background=(0.2, 0.3, 0.4))
    assert jac["color"].shape == (60, 80, 3, 6) and jac["color"].dtype == np.float32
    assert jac["depth"].shape == (60, 80, 6) and jac["occupancy"].shape == (60, 80, 6)
    rng = np.random.default_rng(1)
    v_color = rng.standard_normal((60, 80, 3)).astype(np.float32)
    v_depth = rng.standard_normal((60, 80)).astype(np.float32)
    out = _core.render(room, camera, TRUTH, background=(0.2, 0.3, 0.4))
    vjp = out.backward_pose(v_color, v_depth=v_depth)
    jtv = np.einsum("hwc,hwck->k", v_color.astype(np.float64), jac["color"].astype(np.float64))
    jtv += np.einsum("hw,hwk->k", v_depth.astype(np.float64), jac["depth"].astype(np.float64))
    np.testing.assert_allclose(jtv, vjp, rtol=1e-4, atol=1e-6 * np.abs(vjp).max())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"query_color": np.zeros((60, 81, 3), np.float32)}, "query_color must have shape"),
        ({"query_color": np.zeros((60, 80), np.float32)}, "query_color must have shape"),
        ({"query_color": np.full((60, 80, 3), np.nan, np.float32)}, "non-finite"),
        ({"init_cam_from_world": np.eye(3)}, "cam_from_world"),
        ({"query_depth": np.ones((59, 80), np.float32)}, "query_depth must have shape"),
        ({"keypoints": np.zeros((4, 3))}, "keypoints must have shape"),
        ({"keypoints": np.array([[np.nan, 1.0]])}, "keypoint"),
    ],
)
def test_bad_input_raises_input_error(camera, room, query, kwargs, message):
    args = {"query_color": query, "init_cam_from_world": TRUTH}
    args.update(kwargs)
    color, init = args.pop("query_color"), args.pop("init_cam_from_world")
    with pytest.raises(InputError, match=message):
        _core.refine_pose(room, camera, color, init, **args)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"optimizer": "sgd"}, "optimizer"),
        ({"loss": "l2"}, "loss"),
        ({"gradient_mask": "sobel"}, "gradient_mask"),
        ({"pyramid_levels": 0}, "pyramid_levels"),
        ({"lr": -1.0, "optimizer": "adam"}, "lr"),
        ({"huber_color": 0.0}, "huber_color"),
        ({"gradient_mask": "none", "gradient_threshold": 1.0}, "gradient_threshold"),
        ({"background": (0.0, float("nan"), 0.0)}, "background"),
    ],
)
def test_bad_options_raise_input_error(kwargs, message):
    with pytest.raises(InputError, match=message):
        _core.RefineOptions(**kwargs)


def test_options_show_the_core_presets_and_round_trip():
    gn = _core.RefineOptions()
    text = repr(gn)
    for part in ("optimizer='gauss-newton'", "loss='huber'", "max_iterations=10", "pyramid_levels=2"):
        assert part in text, text
    assert str(gn) == text and text.startswith("RefineOptions(")
    assert gn.optimizer is _core.Optimizer.GAUSS_NEWTON and gn.loss == _core.Loss.HUBER
    assert (gn.huber_color, gn.huber_depth, gn.lambda_geo, gn.min_occupancy) == (0.1, 0.1, 0.01, 0.99)
    assert gn.gradient_mask == _core.GradientMask.MEDIAN and gn.gradient_threshold == pytest.approx(1.1)
    adam = _core.RefineOptions(optimizer="adam")
    assert (adam.loss, adam.max_iterations, adam.pyramid_levels, adam.lr) == (_core.Loss.L1, 50, 1, 1e-3)
    assert adam == _core.RefineOptions(optimizer=_core.Optimizer.ADAM) and adam != gn
    assert _core.RefineOptions(gradient_mask="absolute").gradient_threshold == pytest.approx(1 / 255)
    # Every spelling of the settings gives the same options back.
    custom = _core.RefineOptions(
        optimizer="adam", loss="huber", lr=5e-4, min_step=0.0, background=(0.5, 0.5, 0.5)
    )
    assert _core.RefineOptions(**custom.as_dict()) == custom
    assert eval(repr(custom), {"RefineOptions": _core.RefineOptions}) == custom
    assert pickle.loads(pickle.dumps(custom)) == custom and copy.deepcopy(custom) == custom
    assert json.loads(json.dumps(custom.as_dict()))["lr"] == 5e-4


def test_options_reject_typos_and_bad_values_and_stay_valid():
    with pytest.raises(TypeError, match="optimzer"):
        _core.RefineOptions(optimzer="adam")  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="optimizer"):
        _core.RefineOptions(optimizer=3)  # type: ignore[arg-type]
    options = _core.RefineOptions()
    options.max_iterations = 3
    options.loss = "l1"
    assert options.max_iterations == 3 and options.loss == _core.Loss.L1
    with pytest.raises(InputError, match="pyramid_levels"):
        options.pyramid_levels = 0
    assert options.pyramid_levels == 2  # a refused value leaves the setting as it was
    with pytest.raises(AttributeError):
        options.optimizer = _core.Optimizer.ADAM  # type: ignore[misc]
    with pytest.raises(AttributeError):
        options.max_iteration = 4  # type: ignore[attr-defined]
    with pytest.raises(InputError, match="gradient_threshold"):
        _core.RefineOptions(gradient_mask="none").gradient_threshold = 2.0
    assert _core.Optimizer.ADAM.value == "adam" and str(_core.GradientMask.NONE) == "none"


def test_localize_config_takes_typed_options():
    from logs.localize import LocalizeConfig

    config = LocalizeConfig(
        refiner="adam", refine_options=_core.RefineOptions(optimizer="adam", max_iterations=5)
    )
    assert config.refine_options is not None and config.refine_options.max_iterations == 5
    with pytest.raises(TypeError, match="refine_optons"):
        LocalizeConfig(refine_optons={})  # type: ignore[call-arg]


def test_callback_sees_every_step_and_can_stop(camera, room, query):
    init = _start(3.0, 1.5)
    plain = _core.refine_pose(room, camera, query, init)
    seen: list[_core.IterationRecord] = []
    watched = _core.refine_pose(room, camera, query, init, callback=seen.append)  # returns None: go on
    assert seen == watched.history and watched.status == plain.status
    np.testing.assert_array_equal(watched.cam_from_world, plain.cam_from_world)

    calls: list[int] = []

    def stop_after_two(record: _core.IterationRecord) -> bool:
        calls.append(record.level)
        return len(calls) < 2

    stopped = _core.refine_pose(room, camera, query, init, callback=stop_after_two)
    assert stopped.status == "cancelled" and stopped.iterations == 2 == len(calls)
    # The best iterate so far went through the usual full-resolution accept/reject.
    assert math.isfinite(stopped.final_cost) and stopped.final_cost <= stopped.initial_cost
    assert stopped.accepted == (stopped.final_cost < stopped.initial_cost)

    def fail(record: _core.IterationRecord) -> bool:
        calls.append(-1)
        raise KeyError("stop here")

    calls.clear()
    with pytest.raises(KeyError, match="stop here"):
        _core.refine_pose(room, camera, query, init, callback=fail)
    assert calls == [-1]
    with pytest.raises(TypeError, match="callable"):
        _core.refine_pose(room, camera, query, init, callback=3)  # type: ignore[arg-type]
