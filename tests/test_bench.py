"""`python -m logs bench`: the JSON it writes, the thread setting, and bad input (exit status 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from logs import _core
from logs.cli import main

# The benchmark scene's density at a small size: every pixel covered, so the refiners have pixels to fit.
SMALL = ["--width", "64", "--height", "48", "--fx", "400", "--runs", "2"]


def test_bench_writes_positive_timings_and_settings(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert (
        main(
            ["bench", "--synthetic", "2000", *SMALL, "--sh-degree", "2", "--threads", "1", "--json", str(out)]
        )
        == 0
    )
    results = json.loads(out.read_text())
    for key in ("forward_ms", "backward_ms", "pose_backward_ms"):
        assert results[key] > 0.0, key
    assert set(results["refine_iteration_ms"]) == {"gauss-newton", "adam"}
    assert all(ms > 0.0 for ms in results["refine_iteration_ms"].values())
    s = results["settings"]
    assert (s["num_gaussians"], s["width"], s["height"], s["sh_degree"], s["threads"]) == (2000, 64, 48, 2, 1)
    assert s["fy"] == 400.0 and (s["cx"], s["cy"]) == (32.0, 24.0)
    assert all(n > 0 for n in results["refine_iterations_timed"].values())
    assert s["tile_intersections"] > 0
    assert "forward + full backward" in capsys.readouterr().out
    # The thread setting is restored afterwards.
    assert _core.set_num_threads(None) is None


def test_bench_reads_a_ply_and_truncates_its_sh(tmp_path):
    camera = _core.Camera(400.0, 400.0, 32.0, 24.0, 64, 48)
    _core.synthetic_frustum(200, 3, camera, np.eye(4)).save(tmp_path / "g.ply")
    out = tmp_path / "bench.json"
    args = ["bench", "--ply", str(tmp_path / "g.ply"), *SMALL, "--sh-degree", "1", "--json", str(out)]
    assert main(args) == 0
    s = json.loads(out.read_text())["settings"]
    assert (s["num_gaussians"], s["sh_degree"]) == (200, 1)
    assert s["threads"] == _core.num_threads()


def test_set_num_threads_sets_the_core_pool():
    previous = _core.set_num_threads(3)
    try:
        assert _core.num_threads() == 3
        assert _core.set_num_threads(2) == 3
        assert _core.num_threads() == 2
    finally:
        _core.set_num_threads(previous)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--synthetic", "0", *SMALL], "--synthetic"),
        (["--synthetic", "10", "--width", "0", "--height", "32", "--fx", "40"], "--width"),
        (["--synthetic", "10", "--width", "48", "--height", "32", "--fx", "-1"], "--fx"),
        (["--synthetic", "10", *SMALL, "--threads", "0"], "--threads"),
        (["--synthetic", "10", *SMALL, "--runs", "0"], "--runs"),
        (["--synthetic", "10", *SMALL, "--sh-degree", "4"], "--sh-degree"),
        (["--synthetic", "10", *SMALL, "--pose", "1 0 0"], "--pose"),
        (["--ply", "/nonexistent/map.ply", *SMALL], "/nonexistent/map.ply"),
        (["--synthetic", "10", *SMALL, "--json", "/nonexistent/dir/out.json"], "/nonexistent/dir"),
    ],
)
def test_bench_bad_input_exits_2(args, message, capsys):
    assert main(["bench", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
