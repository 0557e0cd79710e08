"""`logs eval`: ground truth from pose files and datasets, name matching, failures, PnP vs refined, outputs."""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest

from logs import cli
from logs.errors import InputError
from logs.eval_inputs import Diagnostics, load_diagnostics, normalize_names
from logs.eval_results import evaluate_poses, summary_markdown
from logs.evaluate import RECALL_THRESHOLDS
from logs.geometry import exp_so3, make_pose
from logs.poses import write_poses

RECALL_KEYS = [key for key, _, _ in RECALL_THRESHOLDS]


def run_cli(monkeypatch, argv: list[str]) -> int:
    """`logs.cli.main` with only the eval command registered (other commands may not be importable yet)."""
    monkeypatch.setattr(cli, "COMMANDS", {"eval": cli.COMMANDS["eval"]})
    return cli.main(["eval", *[str(a) for a in argv]])


def pose_with_center(rotvec, center) -> np.ndarray:
    r = exp_so3(np.asarray(rotvec, dtype=float))
    return make_pose(r, -r @ np.asarray(center, dtype=float))


# Ground truth: five queries; estimates with known errors (centre offset in m, extra rotation in degrees).
GT = {f"q{i}": pose_with_center([0.1 * i, -0.2, 0.05 * i], [i, 0.5, -1.0]) for i in range(5)}
ERRORS = {"q0": (0.004, 0.5), "q1": (0.015, 1.5), "q2": (0.03, 0.2), "q3": (0.2, 4.0)}  # q4 missing


def estimate(gt: np.ndarray, t_err: float, r_err_deg: float) -> np.ndarray:
    """A pose whose camera centre is ``t_err`` from gt's and whose rotation differs by ``r_err_deg``."""
    r = exp_so3(np.array([0.0, 0.0, 1.0]) * math.radians(r_err_deg)) @ gt[:3, :3]
    center = -gt[:3, :3].T @ gt[:3, 3] + np.array([t_err, 0.0, 0.0])
    return make_pose(r, -r @ center)


ESTIMATES = {name: estimate(GT[name], *ERRORS[name]) for name in ERRORS}


@pytest.fixture
def files(tmp_path):
    write_poses(tmp_path / "gt.txt", GT)
    # Estimates spelled with image suffixes: they must match the bare ground-truth names.
    write_poses(tmp_path / "est.txt", {f"{n}.color.png": p for n, p in ESTIMATES.items()})
    return tmp_path


def diagnostics_records() -> list[dict]:
    """q0..q3 have a PnP pose twice as wrong as the refined one; q2's PnP failed; no record for q4."""
    records = []
    for i, name in enumerate(["q0", "q1", "q2", "q3"]):
        t, r = ERRORS[name]
        coarse = None if name == "q2" else estimate(GT[name], 2 * t, 2 * r).tolist()
        records.append(
            {
                "name": f"{name}.png",
                "status": "ok",
                "coarse_cam_from_world": coarse,
                "cam_from_world": ESTIMATES[name].tolist(),
                "timings": {"retrieval": 0.1 * (i + 1), "pnp": 0.5, "refine": 1.0 + i},
            }
        )
    return records


# ------------------------------------------------------------------------------------------ pose-file GT


def test_eval_pose_file_matches_names_counts_missing_and_writes_outputs(files, monkeypatch, capsys):
    out_json, out_csv, out_md = files / "s.json", files / "q.csv", files / "t.md"
    rc = run_cli(
        monkeypatch,
        [
            files / "est.txt",
            "--gt",
            files / "gt.txt",
            "--json",
            out_json,
            "--csv",
            out_csv,
            "--markdown",
            out_md,
        ],
    )
    assert rc == 0
    stdout = capsys.readouterr().out
    assert stdout.startswith("| metric | est |")
    assert out_md.read_text() == stdout

    summary = json.loads(out_json.read_text())
    assert summary["num_queries"] == 5 and summary["num_failed"] == 1  # q4 is missing: a failure
    assert set(summary["recall"]) == set(RECALL_KEYS)
    # Recalls are fractions of ALL five queries.
    assert summary["recall"]["1cm_1deg"] == pytest.approx(1 / 5)
    assert summary["recall"]["2cm_2deg"] == pytest.approx(2 / 5)
    assert summary["recall"]["5cm_5deg"] == pytest.approx(3 / 5)
    assert summary["recall"]["25cm_2deg"] == pytest.approx(3 / 5)
    assert summary["recall"]["50cm_5deg"] == pytest.approx(4 / 5)
    assert summary["median_translation_m"] == pytest.approx(0.03, abs=1e-9)
    assert summary["median_rotation_deg"] == pytest.approx(1.5, abs=1e-9)
    assert "coarse" not in summary

    with out_csv.open() as f:
        rows = list(csv.DictReader(f))
    assert [r["name"] for r in rows] == ["q0", "q1", "q2", "q3", "q4"]
    assert float(rows[1]["t_err"]) == pytest.approx(0.015) and float(rows[1]["r_err_deg"]) == pytest.approx(
        1.5
    )
    assert rows[4]["status"] == "missing" and math.isinf(float(rows[4]["t_err"]))
    assert not list(files.glob(".*.tmp")), "temporary files left behind"


def test_eval_extra_estimate_is_an_error_unless_allowed(files, monkeypatch, capsys):
    write_poses(files / "extra.txt", {**ESTIMATES, "stranger": GT["q0"]})
    out_json = files / "s.json"
    rc = run_cli(monkeypatch, [files / "extra.txt", "--gt", files / "gt.txt", "--json", out_json])
    assert rc == 2
    err = capsys.readouterr().err
    assert "stranger" in err and "--allow-extra" in err
    assert not out_json.exists()
    rc = run_cli(
        monkeypatch, [files / "extra.txt", "--gt", files / "gt.txt", "--json", out_json, "--allow-extra"]
    )
    assert rc == 0
    summary = json.loads(out_json.read_text())
    assert summary["ignored_names"] == ["stranger"] and summary["num_queries"] == 5
    assert "ignored 1 estimate" in capsys.readouterr().out


def test_eval_scale_multiplies_translation(files, monkeypatch, capsys):
    out_json = files / "s.json"
    assert (
        run_cli(
            monkeypatch, [files / "est.txt", "--gt", files / "gt.txt", "--scale", "10", "--json", out_json]
        )
        == 0
    )
    summary = json.loads(out_json.read_text())
    assert summary["scale"] == 10.0 and summary["median_translation_m"] == pytest.approx(0.3)
    assert "median translation (units)" in capsys.readouterr().out


def test_eval_query_list_restricts_ground_truth(files, monkeypatch, capsys):
    (files / "list.txt").write_text("# two queries\nq1.png\nq4\n")
    out_json = files / "s.json"
    rc = run_cli(
        monkeypatch,
        [
            files / "est.txt",
            "--gt",
            files / "gt.txt",
            "--query-list",
            files / "list.txt",
            "--json",
            out_json,
            "--allow-extra",
        ],
    )
    assert rc == 0
    summary = json.loads(out_json.read_text())
    assert summary["num_queries"] == 2 and summary["num_failed"] == 1
    (files / "bad.txt").write_text("q1\nnope\n")
    rc = run_cli(
        monkeypatch, [files / "est.txt", "--gt", files / "gt.txt", "--query-list", files / "bad.txt"]
    )
    assert rc == 2 and "line 2: 'nope'" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------- diagnostics


def test_eval_diagnostics_pnp_and_refined_side_by_side(files, monkeypatch, capsys):
    (files / "diag.json").write_text(json.dumps(diagnostics_records()))
    out_json, out_csv = files / "s.json", files / "q.csv"
    rc = run_cli(
        monkeypatch,
        [
            files / "est.txt",
            "--gt",
            files / "gt.txt",
            "--diagnostics",
            files / "diag.json",
            "--json",
            out_json,
            "--csv",
            out_csv,
        ],
    )
    assert rc == 0
    captured = capsys.readouterr()
    stdout = captured.out
    assert "| metric | PnP | refined |" in stdout
    assert "differs" not in captured.err  # the records' cam_from_world equal the pose file
    assert "| stage | median time (s) | queries |" in stdout
    assert "| refine | 2.500 | 4 |" in stdout  # median of 1, 2, 3, 4
    assert "status: ok 4" in stdout

    summary = json.loads(out_json.read_text())
    assert summary["method"] == "refined" and summary["num_failed"] == 1
    coarse = summary["coarse"]
    assert coarse["num_queries"] == 5 and coarse["num_failed"] == 2  # q2: null coarse pose; q4: no record
    assert set(coarse["recall"]) == set(RECALL_KEYS)
    assert coarse["recall"]["2cm_2deg"] == pytest.approx(1 / 5)  # q0 (0.8 cm, 1°)
    assert coarse["recall"]["5cm_5deg"] == pytest.approx(2 / 5)  # + q1 (3 cm, 3°)
    timings = summary["timings"]["median_s"]
    assert list(timings) == ["retrieval", "pnp", "refine", "total"]
    assert timings["pnp"] == pytest.approx(0.5) and timings["total"] == pytest.approx(0.25 + 0.5 + 2.5)

    with out_csv.open() as f:
        rows = {r["name"]: r for r in csv.DictReader(f)}
    assert rows["q2"]["pnp_status"] == "failed" and rows["q4"]["pnp_status"] == "missing"
    assert float(rows["q1"]["pnp_t_err"]) == pytest.approx(0.03)
    assert rows["q1"]["time_refine"] == "2.0" and rows["q4"]["time_refine"] == ""
    assert rows["q0"]["diag_status"] == "ok"


def test_evaluate_poses_api_orders_pnp_before_refined():
    diag = Diagnostics({r["name"].removesuffix(".png"): r for r in diagnostics_records()})
    ev = evaluate_poses(ESTIMATES, GT, diagnostics=diag)
    assert list(ev.results) == ["PnP", "refined"] and ev.coarse == "PnP" and ev.main == "refined"
    coarse = {r.name: r for r in ev.results["PnP"].records}
    assert coarse["q0"].t_err == pytest.approx(0.008) and coarse["q0"].r_err == pytest.approx(1.0)
    assert coarse["q2"].status == "failed" and coarse["q4"].status == "missing"
    table = summary_markdown(ev)
    assert table.splitlines()[0] == "| metric | PnP | refined |"
    # Without coarse poses in the diagnostics there is one column, but the timing table stays.
    no_coarse = Diagnostics({"q0": {"timings": {"refine": 0.2}}})
    ev = evaluate_poses(ESTIMATES, GT, diagnostics=no_coarse)
    assert list(ev.results) == ["refined"] and "| refine | 0.200 | 1 |" in summary_markdown(ev)
    # A record whose cam_from_world is not the pose file's is reported.
    assert diag.pose_mismatches(ESTIMATES) == []
    assert diag.pose_mismatches({**ESTIMATES, "q1": GT["q1"]}) == ["q1"]


def test_diagnostics_dict_form_and_errors(tmp_path):
    records = {r["name"]: {k: v for k, v in r.items() if k != "name"} for r in diagnostics_records()}
    (tmp_path / "d.json").write_text(json.dumps(records))
    diag = load_diagnostics(tmp_path / "d.json")
    assert sorted(diag.records) == ["q0", "q1", "q2", "q3"] and diag.has_coarse
    (tmp_path / "q.json").write_text(json.dumps({"queries": diagnostics_records()}))
    assert sorted(load_diagnostics(tmp_path / "q.json").records) == ["q0", "q1", "q2", "q3"]
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_diagnostics(tmp_path / "bad.json")
    (tmp_path / "shape.json").write_text(
        json.dumps([{"name": "q0", "coarse_cam_from_world": [[1, 0], [0, 1]]}])
    )
    with pytest.raises(InputError, match="4x4"):
        load_diagnostics(tmp_path / "shape.json").coarse_estimates()
    (tmp_path / "t.json").write_text(json.dumps([{"name": "q0", "timings": {"pnp": -1}}]))
    with pytest.raises(InputError, match="non-negative"):
        load_diagnostics(tmp_path / "t.json").stage_times()
    with pytest.raises(FileNotFoundError):
        load_diagnostics(tmp_path / "none.json")


def test_names_colliding_after_suffix_stripping_are_an_error():
    with pytest.raises(InputError, match="same query"):
        normalize_names({"a.png": 1, "a.jpg": 2}, "estimates")


def test_eval_bad_inputs_exit_2_and_write_nothing(files, monkeypatch, capsys):
    out_json = files / "s.json"
    cases = [
        ([files / "none.txt", "--gt", files / "gt.txt"], "pose file not found"),
        ([files / "est.txt", "--gt", files / "nowhere"], "ground truth not found"),
        ([files / "est.txt", "--gt", files / "gt.txt", "--format", "llff"], "--format is for a dataset"),
        ([files / "est.txt", "--gt", files], "--format"),
        ([files / "est.txt", "--gt", files / "gt.txt", "--nerf-units"], "--nerf-units needs an LLFF dataset"),
        ([files / "est.txt", "--gt", files / "gt.txt", "--diagnostics", files / "none.json"], "diagnostics"),
    ]
    (files / "broken.txt").write_text("q0 1 0 0\n")
    cases.append(([files / "broken.txt", "--gt", files / "gt.txt"], "broken.txt:1"))
    for argv, message in cases:
        assert run_cli(monkeypatch, [*argv, "--json", out_json]) == 2, argv
        assert message in capsys.readouterr().err, argv
        assert not out_json.exists()


# --------------------------------------------------------------------------------------------- dataset GT


def test_eval_against_a_dataset_query_split(tmp_path, monkeypatch, capsys):
    from synthetic_scene import make_room, view_poses, write_nerfstudio_dataset

    poses = {f"v{i}": p for i, p in enumerate(view_poses(4, seed=2))}
    root = write_nerfstudio_dataset(tmp_path / "ds", make_room(2000), poses, test_names=["v1", "v2", "v3"])
    write_poses(tmp_path / "est.txt", {"images/v1.png": poses["v1"], "images/v2": poses["v2"]})
    out_json = tmp_path / "s.json"
    rc = run_cli(
        monkeypatch, [tmp_path / "est.txt", "--gt", root, "--format", "nerfstudio", "--json", out_json]
    )
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(out_json.read_text())
    assert summary["num_queries"] == 3 and summary["num_failed"] == 1  # v3 missing; v0 is a mapping frame
    assert summary["median_translation_m"] == pytest.approx(0.0, abs=1e-6)
    assert (
        run_cli(monkeypatch, [tmp_path / "est.txt", "--gt", root, "--format", "nerfstudio", "--nerf-units"])
        == 2
    )
    assert "no nerf_scale" in capsys.readouterr().err


def write_tiny_llff(root, cam_from_worlds: list[np.ndarray], nears: list[float]):
    """An LLFF folder: poses_bounds.npy (LLFF [down, right, back] camera-to-world) + images_8 of 64x48."""
    (root / "images_8").mkdir(parents=True)
    rows = []
    for i, (pose, near) in enumerate(zip(cam_from_worlds, nears, strict=True)):
        c2w = np.linalg.inv(pose)
        right, down, forward = c2w[:3, 0], c2w[:3, 1], c2w[:3, 2]
        m = np.stack([down, right, -forward, c2w[:3, 3], [384.0, 512.0, 400.0]], axis=1)  # hwf at full size
        rows.append(np.concatenate([m.reshape(-1), [near, 10.0]]))
        cv2.imwrite(str(root / "images_8" / f"IMG_{i:04d}.png"), np.full((48, 64, 3), 128, np.uint8))
    np.save(root / "poses_bounds.npy", np.array(rows))
    return root


def test_eval_nerf_units_from_an_llff_dataset(tmp_path, monkeypatch, capsys):
    gt = [pose_with_center([0.0, 0.1 * i, 0.0], [0.1 * i, 0.0, 0.0]) for i in range(3)]
    root = write_tiny_llff(tmp_path / "llff", gt, nears=[2.0, 4.0, 3.0])
    # Query split = every 8th image = IMG_0000 only; estimate 0.01 world units off.
    write_poses(tmp_path / "est.txt", {"IMG_0000": estimate(gt[0], 0.01, 1.0)})
    out_json = tmp_path / "s.json"
    rc = run_cli(
        monkeypatch,
        [tmp_path / "est.txt", "--gt", root, "--format", "llff", "--nerf-units", "--json", out_json],
    )
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(out_json.read_text())
    nerf_scale = 1.0 / (0.75 * 2.0)
    assert summary["scale"] == pytest.approx(nerf_scale)
    assert summary["median_translation_m"] == pytest.approx(0.01 * nerf_scale)
    assert summary["success"] == {"t": 0.05, "r_deg": 5.0, "rate": 1.0}
    assert "success (t < 0.05, r < 5°) (%) | 100.0 |" in capsys.readouterr().out
