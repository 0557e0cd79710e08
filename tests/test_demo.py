"""`logs demo` end to end on a reduced setting: the synthetic room is mapped, localized and reported."""

from __future__ import annotations

import json

from logs.cli import main
from logs.demo import run_demo


def test_demo_localizes_the_synthetic_queries_and_writes_the_report(tmp_path):
    results = run_demo(tmp_path, num_mapping=6, iterations=300)
    assert set(results) == {"PnP", "Adam", "Gauss-Newton"}
    for method, result in results.items():
        assert result.num_queries == 5 and result.num_failed == 0, method
        # Exact ground truth and a clean texture: every method is within a few centimetres.
        assert result.median_translation_m < 0.03 and result.median_rotation_deg < 0.5, (
            method,
            result.to_dict(),
        )
    report = tmp_path / "report"
    assert (
        (report / "index.html").is_file()
        and (report / "cdf.png").is_file()
        and (report / "scatter.png").is_file()
    )
    html = (report / "index.html").read_text()
    assert "cdf.png" in html and "overlays/" in html
    assert len(list((report / "overlays").glob("*.png"))) >= 3
    for name in ("poses_pnp.txt", "poses_gauss_newton.txt", "diagnostics_adam.json"):
        assert (tmp_path / name).is_file(), name
    # Exact poses: alignment corrects only the bias of this short-trained map at its own views (cm-level).
    for record in json.loads((tmp_path / "diagnostics_gauss_newton.json").read_text())["queries"]:
        alignment = record["refinement"]["alignment"]
        assert alignment["applied"] and len(alignment["anchors"]) == 3, alignment
        assert alignment["translation"] < 0.03, alignment


def test_cli_reports_bad_input_with_exit_status_2(tmp_path, capsys):
    status = main(
        [
            "localize",
            str(tmp_path / "no-map"),
            "--images",
            str(tmp_path),
            "--intrinsics",
            "1 1 0 0",
            "--out",
            str(tmp_path / "p.txt"),
        ]
    )
    assert status == 2
    assert "no-map" in capsys.readouterr().err
    assert not (tmp_path / "p.txt").exists()
