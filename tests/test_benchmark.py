"""`logs benchmark` on one machine: a spec of the tiny real dataset maps, localizes and evaluates it, its row
is what `logs eval` says of the files it wrote, ``--resume`` keeps finished rows, and bad specs are refused in
one line before any work."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny_map import AVAILABLE, MISSING_REASON, QUERIES

from logs import cli
from logs.benchmark import load_spec
from logs.errors import InputError
from logs.poses import read_poses

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)

# The settings of the `world` fixture's map (tiny_map.make_world).
SPEC = """
[defaults]
format = "7scenes"
map = {{ iterations = 30, downscale = 8, pseudo_views_per_pair = 0 }}
localize = {{ min_confidence = 0 }}  # plumbing: the tiny map's poses are uncertain at the default threshold

[[scene]]
name = "tiny"
dataset = "{dataset}"

[evaluation]
recalls = ["5cm_5deg", "50cm_5deg"]
"""


@pytest.fixture(scope="module")
def benchmarked(world, tmp_path_factory):
    """One run of `logs benchmark` over the tiny dataset: (spec path, out folder)."""
    root = tmp_path_factory.mktemp("benchmark")
    spec = root / "spec.toml"
    spec.write_text(SPEC.format(dataset=world.dataset))
    assert cli.main(["benchmark", str(spec), "--out", str(root / "out")]) == 0
    return spec, root / "out"


def test_the_benchmark_maps_localizes_and_tabulates_each_scene(world, benchmarked):
    _, out = benchmarked
    assert (out / "maps" / "tiny" / "gaussians.ply").read_bytes() == (
        world.map_dir / "gaussians.ply"
    ).read_bytes()
    poses = read_poses(out / "poses" / "tiny.txt")
    assert sorted(poses) == QUERIES
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["name"] for r in rows] == ["tiny"] and rows[0]["queries"] == len(QUERIES)
    assert set(rows[0]["metrics"]) == {"PnP", "refined"}
    table = (out / "results.md").read_text()
    assert "| tiny | 3 | 2 |" in table and "refined 50 cm, 5° (%)" in table
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert (
        header[:5] == ["scene", "mapping", "queries", "PnP_t", "PnP_r"]
        and "refined_recall_5cm_5deg" in header
    )


def test_a_row_is_what_logs_eval_says_of_the_written_files(world, benchmarked, tmp_path):
    _, out = benchmarked
    row = json.loads((out / "scenes" / "tiny.json").read_text())
    names = tmp_path / "queries.txt"
    names.write_text("\n".join(QUERIES) + "\n")
    summary = tmp_path / "eval.json"
    argv = ["eval", out / "poses" / "tiny.txt", "--gt", world.dataset, "--format", "7scenes"]
    argv += ["--query-list", names, "--diagnostics", out / "diagnostics" / "tiny.json", "--json", summary]
    assert cli.main([str(a) for a in argv]) == 0
    evaluated = json.loads(summary.read_text())
    for key in ("median_translation_m", "median_rotation_deg", "recall", "num_failed"):
        assert row["metrics"]["refined"][key] == evaluated[key], key
        assert row["metrics"]["PnP"][key] == evaluated["coarse"][key], key


def test_resume_keeps_the_finished_rows(benchmarked, capsys):
    spec, out = benchmarked
    before = (out / "maps" / "tiny" / "map.json").stat().st_mtime_ns
    rows = (out / "results.json").read_text()
    assert cli.main(["benchmark", str(spec), "--out", str(out), "--resume"]) == 0
    assert "resuming: 1 of 1 scenes are done already" in capsys.readouterr().out
    assert (out / "maps" / "tiny" / "map.json").stat().st_mtime_ns == before
    assert json.loads((out / "results.json").read_text()) == json.loads(rows)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("[[scene]]\nname = 'a'\nformat = '7scenes'\n", "missing 'dataset'"),
        ("[[scene]]\nname = 'a'\ndataset = 'D'\nformat = 'nope'\n", "unknown format 'nope'"),
        (
            "[[scene]]\nname = 'a'\ndataset = 'D'\nformat = '7scenes'\nmap = { iterations = 'many' }\n",
            "map.iterations must be int",
        ),
        (
            "[[scene]]\nname = 'a'\ndataset = 'D'\nformat = '7scenes'\nmap = { iterations = 0 }\n",
            "iterations must be >= 1",
        ),
        (
            "[[scene]]\nname = 'a'\ndataset = 'D'\nformat = '7scenes'\nsplits = 3\n",
            "unknown key(s) ['splits']",
        ),
        ("[[scene]]\nname = 'a/b'\ndataset = 'D'\nformat = '7scenes'\n", "plain file name"),
        ("[[scene]]\nname = 'a'\ndataset = 'D'\nformat = '7scenes'\n" * 2, "appear more than once"),
        (
            "[[scene]]\nname = 'a'\ndataset = 'D'\nformat = '7scenes'\n[evaluation]\nrecalls = ['1mm']\n",
            "recalls",
        ),
        ("[[scene]\n", "not valid TOML"),
        ("title = 'x'\n", "unknown top-level key"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_problem(tmp_path, body, message):
    spec = tmp_path / "spec.toml"
    spec.write_text(body)
    with pytest.raises(InputError, match=None) as caught:
        load_spec(spec)
    assert message in str(caught.value) and str(spec) in str(caught.value)


def test_the_cli_refuses_a_bad_spec_in_one_line_before_writing_anything(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"scene": [{"name": "a", "dataset": "missing", "format": "7scenes"}]}))
    assert cli.main(["benchmark", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("logs benchmark: error:") and "dataset not found" in err[0]
    assert not (tmp_path / "out").exists()


def test_relative_paths_are_relative_to_the_spec_file(tmp_path):
    (tmp_path / "specs").mkdir()
    spec = tmp_path / "specs" / "spec.toml"
    spec.write_text(
        "[[scene]]\nname = 'a'\ndataset = '../data'\nformat = '7scenes'\nsplit = { train_list = 'l.txt' }\n"
    )
    scene = load_spec(spec).scenes[0]
    assert scene.dataset == tmp_path / "data" and scene.split["train_list"] == tmp_path / "specs" / "l.txt"
    assert np.isclose(scene.map_config.downscale, 2.0)  # the 7scenes format preset
