"""logs.report: plots, overlays and index.html; `logs eval --report` end to end on a synthetic scene."""

from __future__ import annotations

import json
import math
import re

import cv2
import numpy as np
import pytest
from PIL import Image
from synthetic_scene import HEIGHT, WIDTH, make_room, view_poses, write_map, write_nerfstudio_dataset

from logs import cli, report
from logs.datasets import load_dataset
from logs.evaluate import EvalResult, QueryRecord
from logs.geometry import exp_se3
from logs.poses import write_poses


def png(path) -> Image.Image:
    with Image.open(path) as im:
        im.verify()  # a complete, valid PNG
    im = Image.open(path)
    assert im.format == "PNG"
    return im


def result(errors: dict[str, tuple[float, float] | None]) -> EvalResult:
    records = [
        QueryRecord(n, math.inf, math.inf, "failed") if e is None else QueryRecord(n, e[0], e[1], "ok")
        for n, e in errors.items()
    ]
    return EvalResult.from_records(records)


PNP = result({"a": (0.05, 2.0), "b": (0.2, 6.0), "c": None, "d": (0.01, 0.5), "e": (0.0, 0.0)})
REFINED = result({"a": (0.01, 0.4), "b": (0.04, 1.0), "c": None, "d": (0.005, 0.2), "e": (0.0, 0.0)})


def test_report_without_overlays_writes_plots_and_page(tmp_path):
    files = report.write_report(
        tmp_path / "rep", {"PnP": PNP, "refined": REFINED}, attachments={"metrics.json": "{}\n"}
    )
    assert png(files.cdf).size == report.CDF_SIZE
    assert png(files.scatter).size == report.SCATTER_SIZE
    page = files.index.read_text()
    assert 'src="cdf.png"' in page and 'src="scatter.png"' in page and 'href="metrics.json"' in page
    assert "<th>PnP</th><th>refined</th>" in page  # the summary table
    assert not re.search(r'(src|href)="(/|[a-z]+:)', page), "links must be relative"
    assert (tmp_path / "rep" / "metrics.json").read_text() == "{}\n"
    assert files.overlays == {}
    assert not list((tmp_path / "rep").glob(".*.tmp"))


def test_single_result_and_bad_arguments(tmp_path):
    files = report.write_report(tmp_path / "one", REFINED, translation_unit="m")
    assert png(files.cdf).size == report.CDF_SIZE and "<th>estimate</th>" in files.index.read_text()
    with pytest.raises(ValueError, match="translation_unit"):
        report.write_report(tmp_path / "x", REFINED, translation_unit="mm")
    with pytest.raises(ValueError, match="attachment"):
        report.write_report(tmp_path / "x", REFINED, attachments={"../evil.txt": ""})


def test_select_overlay_queries_worst_then_best():
    res = result({f"q{i}": (0.01 * (i + 1), 0.1 * (i + 1)) for i in range(8)} | {"bad": None})
    assert report.select_overlay_queries(res, 4, {r.name for r in res.records}) == ["q7", "q6", "q1", "q0"]
    assert report.select_overlay_queries(res, 3, {"q0", "q5", "bad"}) == ["q5", "q0"]  # fewer than asked
    assert report.select_overlay_queries(res, 0, {"q0"}) == []


def test_diagonal_split_and_compose_sizes():
    a, b = np.zeros((4, 6, 3), np.float32), np.ones((4, 6, 3), np.float32)
    split = report.diagonal_split(a, b)
    assert split[0, 0, 0] == 0.0 and split[-1, -1, 0] == 1.0  # upper-left query, lower-right render
    assert split[:, :, 0].mean() == pytest.approx(0.5, abs=0.1)
    img = report.compose_overlay(a, b, title="t")
    assert img.dtype == np.uint8 and img.shape == (report.OVERLAY_HEADER + 4, 2 * 6 + report.OVERLAY_GAP, 3)
    img = report.compose_overlay(a, b, mask=np.ones((4, 6), bool))
    assert img.shape[1] == 3 * 6 + 2 * report.OVERLAY_GAP


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A room map and a nerfstudio dataset rendered from it: v0 maps, v1..v5 are queries."""
    tmp = tmp_path_factory.mktemp("scene")
    room = make_room(20000)
    poses = {f"v{i}": p for i, p in enumerate(view_poses(6, seed=4))}
    root = write_nerfstudio_dataset(tmp / "ds", room, poses, test_names=[f"v{i}" for i in range(1, 6)])
    map_dir = write_map(tmp / "map", room, {"images/v0": poses["v0"]})
    return {"room": room, "poses": poses, "root": root, "map": map_dir, "tmp": tmp}


def test_report_overlays_with_mask(scene, tmp_path):
    dataset = load_dataset(scene["root"], "nerfstudio")
    frames = dataset.by_name()
    rng = np.random.default_rng(0)
    estimates, errors = {}, {}
    for i in range(1, 6):
        name = f"images/v{i}"
        estimates[name] = (
            exp_se3(np.r_[rng.normal(0, 0.01 * i, 3), rng.normal(0, 0.005 * i, 3)])
            @ frames[name].cam_from_world
        )
        errors[name] = (0.01 * i, 0.3 * i)
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    mask[10:30, 10:50] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    sources = {
        n: report.OverlaySource(
            frames[n].image_path,
            frames[n].intrinsics,
            estimates[n],
            mask_path=tmp_path / "mask.png" if n == "images/v1" else None,
        )
        for n in estimates
    }
    sources["images/v5"] = report.OverlaySource(
        frames["images/v5"].image_path,
        frames["images/v5"].intrinsics,
        estimates["images/v5"],
        tmp_path / "none.png",
    )
    files = report.write_report(
        tmp_path / "rep", result(errors), gaussians=scene["room"], overlay_sources=sources, num_overlays=2
    )
    # Worst (v5, whose mask file is missing: drawn without it, with a note) and best (v1, with its mask).
    assert list(files.overlays) == ["images/v5", "images/v1"]
    assert any("none.png" in note for note in files.notes)
    worst, best = (png(files.overlays[n]) for n in files.overlays)
    assert (
        worst.size == (2 * WIDTH + report.OVERLAY_GAP, report.OVERLAY_HEADER + HEIGHT) and worst.mode == "RGB"
    )
    assert best.size == (3 * WIDTH + 2 * report.OVERLAY_GAP, report.OVERLAY_HEADER + HEIGHT)
    page = files.index.read_text()
    for path in files.overlays.values():
        assert f'src="overlays/{path.name}"' in page
    assert "/" not in files.overlays["images/v1"].name.removeprefix("overlays")

    # The lower-right half of the first panel is the render: at the true pose it matches the query image.
    exact = report.OverlaySource(
        frames["images/v2"].image_path, frames["images/v2"].intrinsics, frames["images/v2"].cam_from_world
    )
    image, _ = report.render_overlay(scene["room"], exact)
    diff_panel = image[report.OVERLAY_HEADER + 16 :, WIDTH + report.OVERLAY_GAP :]
    assert diff_panel.mean() < 20, "render at the true pose should differ little from the query"


def test_eval_report_end_to_end(scene, tmp_path, monkeypatch, capsys):
    poses = scene["poses"]
    estimates = {
        f"images/v{i}.png": exp_se3(np.r_[0.002 * i, 0, 0, 0, 0.001 * i, 0]) @ poses[f"v{i}"]
        for i in range(1, 5)
    }
    write_poses(tmp_path / "est.txt", estimates)  # v5 missing
    diag = [
        {
            "name": f"images/v{i}",
            "status": "ok",
            "coarse_cam_from_world": poses[f"v{i}"].tolist(),
            "timings": {"refine": 0.1},
        }
        for i in range(1, 6)
    ]
    (tmp_path / "diag.json").write_text(json.dumps(diag))
    monkeypatch.setattr(cli, "COMMANDS", {"eval": cli.COMMANDS["eval"]})
    argv = ["eval", str(tmp_path / "est.txt"), "--gt", str(scene["root"]), "--format", "nerfstudio",
            "--diagnostics", str(tmp_path / "diag.json"), "--report", str(tmp_path / "rep"),
            "--map", str(scene["map"]), "--overlays", "3"]  # fmt: skip
    assert cli.main(argv) == 0, capsys.readouterr().err
    rep = tmp_path / "rep"
    page = (rep / "index.html").read_text()
    overlays = sorted((rep / "overlays").glob("*.png"))
    assert len(overlays) == 3
    for path in [rep / "cdf.png", rep / "scatter.png", *overlays]:
        png(path)
        assert path.relative_to(rep).as_posix() in page
    metrics = json.loads((rep / "metrics.json").read_text())
    assert metrics["num_failed"] == 1 and metrics["coarse"]["num_failed"] == 0
    assert "queries.csv" in page and (rep / "queries.csv").read_text().startswith(
        "name,status,t_err,r_err_deg"
    )

    # Without --map: plots and page, no overlays, a note saying why.
    assert cli.main(argv[:-4] + ["--report", str(tmp_path / "rep2")]) == 0
    assert "pass --map" in (tmp_path / "rep2" / "index.html").read_text()
    assert not (tmp_path / "rep2" / "overlays").exists()
