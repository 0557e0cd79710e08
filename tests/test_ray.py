"""The Ray backend (`logs.distributed`) on a local Ray instance with 2 CPUs: `logs localize --ray` writes the
single-machine run's pose file and diagnostics (shared and shipped map), a worker killed mid-run has its query
retried and every query is written exactly once, a query that kills its worker every time is given up with the
others written, and `logs map --ray` (per-image stages as Ray tasks) builds the single-machine map.

Needs the optional extra (``pip install '.[ray]'``; CI installs it) and the redkitchen test data."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from tiny_map import AVAILABLE, MISSING_REASON, make_world

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install '.[ray]' (CI installs it)")

from logs import cli  # noqa: E402
from logs.distributed import (  # noqa: E402
    LocalizerWorker,
    RayExecutor,
    RayOptions,
    choose_files,
    localize_on_ray,
)
from logs.errors import LogsError  # noqa: E402
from logs.localize import (  # noqa: E402
    LocalizeConfig,
    Localizer,
    ResultWriter,
    check_query_inputs,
    query_frames_from_dataset,
)
from logs.poses import read_poses  # noqa: E402

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)

# Eight redkitchen frames: 0, 20, 40, 60 map, 10, 30, 50, 70 are the queries.
FRAMES = list(range(0, 80, 10))
QUERIES = [f"frame-{i:06d}" for i in FRAMES if i % 20]


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance with 2 CPUs for the module (the commands use it instead of starting their own)."""
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def world4(tmp_path_factory):
    """A tiny real map with four queries (`tiny_map.make_world` on eight frames)."""
    return make_world(tmp_path_factory.mktemp("ray-world"), FRAMES)


def localize_argv(world, out: Path, *extra: str) -> list[str]:
    # --min-confidence 0: every pose is written (plumbing; the tiny map's poses may be uncertain)
    argv = [
        "localize",
        world.map_dir,
        "--dataset",
        world.dataset,
        "--format",
        "7scenes",
        "--min-confidence",
        "0",
    ]
    return [str(a) for a in [*argv, "--out", out / "poses.txt", "--diagnostics", out / "diag.json", *extra]]


@pytest.fixture(scope="module")
def single(world4, tmp_path_factory):
    """The single-machine run: (poses, diagnostics document)."""
    out = tmp_path_factory.mktemp("single")
    assert cli.main(localize_argv(world4, out)) == 0
    return read_poses(out / "poses.txt"), json.loads((out / "diag.json").read_text())


def without_timings(record: dict) -> dict:
    """A diagnostics record without what depends on the clock."""
    record = {k: v for k, v in record.items() if k != "timings"}
    if "refinement" in record:
        record["refinement"] = {k: v for k, v in record["refinement"].items() if k != "seconds"}
    return record


def assert_same_as_single(single, poses: dict, document: dict, queries: list[str] = QUERIES) -> None:
    """The pose file and the diagnostics are the single-machine run's (of its first ``queries``)."""
    reference_poses, reference = single
    assert sorted(poses) == queries and set(queries) <= set(reference_poses)
    for name in queries:
        assert np.max(np.abs(poses[name] - reference_poses[name])) <= 1e-9, name
    assert document["settings"] == reference["settings"]
    assert [r["name"] for r in document["queries"]] == queries  # each once, in query order
    assert [without_timings(r) for r in document["queries"]] == [
        without_timings(r) for r in reference["queries"][: len(queries)]
    ]


@pytest.mark.parametrize(("files", "limit"), [("shared", 4), ("ship", 2)])
def test_localize_on_ray_writes_the_single_machine_pose_file_and_diagnostics(
    ray_local, world4, single, tmp_path, capsys, files, limit
):
    ray_options = ["--ray", "--ray-workers", "2", "--ray-files", files, "--limit", str(limit)]
    assert cli.main(localize_argv(world4, tmp_path, *ray_options)) == 0
    out = capsys.readouterr()
    # Both workers are asked for; a worker that starts after the other has done every query takes none
    # (seen with 2 queries on a loaded machine), so only "of 2" is certain.
    assert f"files {files}" in out.out and "of 2 workers" in out.out, out.out
    assert ("shipping the map" in out.err) == (files == "ship")
    document = json.loads((tmp_path / "diag.json").read_text())
    assert_same_as_single(single, read_poses(tmp_path / "poses.txt"), document, QUERIES[:limit])


def test_auto_reads_the_files_in_place_when_every_node_sees_them(ray_local, world4):
    frames = query_frames_from_dataset(world4.dataset, "7scenes", None, Localizer(world4.map_dir).info)
    mode, reason = choose_files(ray_local, "auto", world4.map_dir, frames, False, 1)
    assert mode == "shared" and "every node (1)" in reason


def dying_worker(victim: str, marker: Path, every_time: bool = False) -> type:
    """A `LocalizerWorker` that kills its own process when it is given ``victim`` (the first time only, which
    ``marker`` records across processes, unless ``every_time``)."""

    class DyingWorker(LocalizerWorker):
        def localize(self, frame, files=None):
            if frame.name == victim:
                first = not marker.exists()
                marker.touch()
                if first or every_time:
                    os._exit(1)
            return super().localize(frame, files)

    return DyingWorker


def run_batch(world, out: Path, worker_class: type, options: RayOptions, frames=None):
    config = LocalizeConfig(min_confidence=0.0)  # as localize_argv: every pose is written
    localizer = Localizer(world.map_dir, config)
    if frames is None:
        frames = query_frames_from_dataset(world.dataset, "7scenes", None, localizer.info)
    check_query_inputs(frames, False)
    writer = ResultWriter(
        out / "poses.txt", out / "diag.json", localizer.settings(), [f.name for f in frames]
    )
    writer.write()
    try:
        stats = localize_on_ray(frames, config, writer, world.map_dir, options, worker_class=worker_class)
    finally:
        document = json.loads((out / "diag.json").read_text())
    return stats, document


def test_a_worker_killed_mid_run_has_its_query_retried_and_every_query_is_written_once(
    ray_local, world4, single, tmp_path
):
    marker = tmp_path / "killed"
    worker = dying_worker(QUERIES[1], marker)
    stats, document = run_batch(world4, tmp_path, worker, RayOptions(workers=2, files="shared"))
    assert marker.exists(), "the victim query never ran"
    assert stats.replaced_workers == 1 and stats.retried_queries == 1 and stats.queries == len(QUERIES)
    # Two workers, then the replacement — which reports in only if it has loaded the map before the surviving
    # worker finished the other queries (a query takes well under the map's load time now).
    assert stats.duplicates == 0 and stats.threads in ([1, 1], [1, 1, 1])
    assert_same_as_single(single, read_poses(tmp_path / "poses.txt"), document)


def test_a_query_that_kills_every_worker_is_given_up_and_the_others_are_written(
    ray_local, world4, single, tmp_path
):
    localizer = Localizer(world4.map_dir)
    frames = query_frames_from_dataset(world4.dataset, "7scenes", None, localizer.info)[:2]
    worker = dying_worker(frames[0].name, tmp_path / "killed", every_time=True)
    with pytest.raises(LogsError, match=rf"1 queries were not localized.*died 2 times.*{frames[0].name}"):
        run_batch(world4, tmp_path, worker, RayOptions(workers=1, files="shared", max_attempts=2), frames)
    poses = read_poses(tmp_path / "poses.txt")
    assert sorted(poses) == [frames[1].name]
    np.testing.assert_allclose(poses[frames[1].name], single[0][frames[1].name], atol=1e-9)


def test_map_on_ray_runs_sift_as_tasks_and_builds_the_single_machine_map(ray_local, world4, tmp_path, capsys):
    argv = ["map", world4.dataset, "--format", "7scenes", "--out", tmp_path / "map", "--ray"]
    argv += ["--iterations", "30", "--downscale", "8", "--pseudo-views", "0"]  # world4's map settings
    assert cli.main([str(a) for a in argv]) == 0
    assert "sift (ray)" in capsys.readouterr().err  # the tasks' progress bar
    for part in ("gaussians.ply", "features.npz", "retrieval.npz"):
        assert (tmp_path / "map" / part).read_bytes() == (world4.map_dir / part).read_bytes(), part


def test_multi_view_stereo_sweeps_as_ray_tasks_equal_the_all_views_call(ray_local, world4):
    from logs.datasets import load_dataset, select_split
    from logs.depth_prior import mvs_priors
    from logs.mapdir import Map
    from logs.mapping import MapConfig, load_views

    mapping, _ = select_split(load_dataset(world4.dataset, "7scenes"))
    views = load_views(mapping, MapConfig(downscale=8, depth="none"))
    model = Map.load(world4.map_dir).sparse_model()
    here = mvs_priors(views, model)
    on_ray = mvs_priors(views, model, executor=RayExecutor())
    assert len(here) == len(on_ray) == len(mapping)
    for (d1, c1), (d2, c2) in zip(here, on_ray, strict=True):
        assert np.array_equal(d1, d2) and np.array_equal(c1, c2)
        assert np.count_nonzero(d1) > 0


def test_benchmark_on_ray_runs_one_task_per_scene_with_the_single_machine_results(
    ray_local, world4, single, tmp_path, capsys
):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        f'[defaults]\nformat = "7scenes"\ndataset = "{world4.dataset}"\n'
        "map = { iterations = 30, downscale = 8, pseudo_views_per_pair = 0 }\n"  # world4's map
        '[[scene]]\nname = "all"\nlocalize = { limit = 2 }\n'
        '[[scene]]\nname = "three"\nsplit = { train_count = 3 }\nlocalize = { limit = 1, refine = false }\n'
    )
    assert cli.main(["benchmark", str(spec), "--out", str(tmp_path / "out"), "--ray"]) == 0
    assert "2 scenes as Ray tasks with 1, 1 CPUs each" in capsys.readouterr().err
    out = tmp_path / "out"
    assert (out / "maps" / "all" / "gaussians.ply").read_bytes() == (
        world4.map_dir / "gaussians.ply"
    ).read_bytes()
    poses = read_poses(out / "poses" / "all.txt")
    assert sorted(poses) == QUERIES[:2]
    for name in poses:
        assert np.max(np.abs(poses[name] - single[0][name])) <= 1e-9
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["name"] for r in rows] == ["all", "three"]
    assert [r["map"]["mapping_views"] for r in rows] == [4, 3] and set(rows[1]["metrics"]) == {"PnP"}
