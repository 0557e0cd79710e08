"""The LLFF pose-recovery protocol (`logs eval --protocol perturb`) on a synthetic LLFF-layout dataset."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from logs import _core
from logs.cli import main
from logs.mapping import MapConfig, build_map
from logs.protocol import pose_recovery
from logs.synthetic import DEMO_INTRINSICS, ground_truth_map, trajectory


@pytest.fixture(scope="module")
def llff_map(tmp_path_factory):
    """The synthetic room written as LLFF (`poses_bounds.npy` + `images_8/`), mapped with 1 image in 2."""
    root = tmp_path_factory.mktemp("llff")
    (root / "images_8").mkdir()
    intr = DEMO_INTRINSICS
    camera = _core.Camera(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)
    gt = ground_truth_map(150_000)
    rows = []
    # LLFF's test split is every 8th image by name (0 and 8 here): give those names to interior poses of the
    # trajectory, so the queries lie between mapping views.
    poses = trajectory(9)
    order = [3, 0, 1, 2, 4, 6, 7, 8, 5]
    for k, pose in enumerate(poses[i] for i in order):
        rgb = np.clip(_core.render(gt, camera, pose, background=(0.5, 0.5, 0.5)).color, 0, 1)
        cv2.imwrite(
            str(root / "images_8" / f"IMG_{k:04d}.png"),
            cv2.cvtColor((rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR),
        )
        c2w = np.linalg.inv(pose)
        # LLFF columns: [down, right, backwards] = OpenCV [y, x, -z]; hwf at full (8x) resolution.
        llff = np.stack(
            [c2w[:3, 1], c2w[:3, 0], -c2w[:3, 2], c2w[:3, 3], [intr.height * 8, intr.width * 8, intr.fx * 8]],
            axis=1,
        )
        rows.append(np.concatenate([llff.ravel(), [1.0, 8.0]]))
    np.save(root / "poses_bounds.npy", np.array(rows))
    out = root / "map"
    build_map(
        root,
        "llff",
        out,
        MapConfig(iterations=600, downscale=1.0, depth="none"),
        split={"train_every": 1},
        dataset_options={},
    )
    return out


def test_recovery_starts_in_the_preset_range_and_never_ends_worse(llff_map):
    run = pose_recovery(llff_map, preset="small", refiner="gauss-newton", seed=0, reinit=None)
    assert run.result.num_queries == 2
    errors = [(r.name, r.t_err, r.r_err) for r in run.result.records]
    starts = [(r.name, r.t_err, r.r_err) for r in run.start.records]
    assert run.success >= run.success_start
    # The starts follow the "small" preset in NeRF units (0.1 units, 20°), and accept/reject keeps the start
    # when refinement does not lower the cost with the view still on the map: no query ends worse.
    for (name, t, r), (_, t0, r0) in zip(errors, starts, strict=True):
        assert t0 <= 0.1 + 1e-9 and r0 <= 20.0 + 1e-9, (name, t0, r0)
        assert r <= r0 + 1e-9 and t <= t0 + 1e-9, (name, (t0, r0), (t, r))


def test_reinitialisation_from_renders_recovers_medium_perturbations(llff_map):
    """δm starts (20-40°) are beyond photometric descent; matching the query against renders at the start
    brings them into its basin."""
    alone = pose_recovery(llff_map, preset="medium", refiner="gauss-newton", seed=0, reinit=None)
    run = pose_recovery(llff_map, preset="medium", refiner="gauss-newton", seed=0)
    assert all("rounds" in r["reinit"] for r in run.records)
    assert run.success == 1.0 and run.success > alone.success, (
        [(r.t_err, r.r_err) for r in run.result.records],
        run.records,
    )


def test_perturb_protocol_cli_prints_a_row_per_preset_and_refiner(llff_map, tmp_path, capsys):
    status = main(
        [
            "eval",
            "--protocol",
            "perturb",
            "--map",
            str(llff_map),
            "--preset",
            "small",
            "--refiner",
            "gauss-newton",
            "--json",
            str(tmp_path / "s.json"),
        ]
    )
    assert status == 0
    out = capsys.readouterr().out
    assert "| small | gauss-newton |" in out
    assert (tmp_path / "s.json").is_file()
