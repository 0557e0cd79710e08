"""The per-item executor hook (`logs.executor`) and the Ray option without Ray: a stage run through an
executor gives the numbers of its own loop, the single-machine path never imports Ray, and ``--ray`` without
Ray installed ends with one line saying how to install it (status 2, nothing written). No Ray needed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny_map import AVAILABLE, MISSING_REASON

from logs.datasets import load_dataset, select_split
from logs.depth_prior import mvs_priors
from logs.executor import serial
from logs.mapdir import Map
from logs.mapping import MapConfig, load_views
from logs.sfm import extract_features

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)


def run_python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter importing the installed logs, as the test process does (a path to the
    source tree would miss the built extension when the package is installed, not editable)."""
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_sift_through_an_executor_equals_the_plain_loop(world):
    mapping, _ = select_split(load_dataset(world.dataset, "7scenes"))
    plain = extract_features(mapping, progress=False)
    calls = []

    def recording(fn, items, *, desc):
        calls.append((desc, len(items)))
        return serial(fn, items, desc=desc)

    through = extract_features(mapping, executor=recording)
    assert calls == [("sift", len(mapping))]
    assert list(through) == list(plain) == [f.name for f in mapping]
    for name in plain:
        assert np.array_equal(through[name].keypoints, plain[name].keypoints)
        assert np.array_equal(through[name].descriptors, plain[name].descriptors)


def test_mvs_sweeps_through_an_executor_equal_the_all_views_call(world):
    mapping, _ = select_split(load_dataset(world.dataset, "7scenes"))
    views = load_views(mapping, MapConfig(downscale=8, depth="none"))
    model = Map.load(world.map_dir).sparse_model()
    plain = mvs_priors(views, model)
    through = mvs_priors(views, model, executor=serial)
    for (d1, c1), (d2, c2) in zip(plain, through, strict=True):
        assert np.array_equal(d1, d2) and np.array_equal(c1, c2)
    assert sum(np.count_nonzero(d) for d, _ in plain) > 0


def test_the_single_machine_path_never_imports_ray(world, tmp_path):
    argv = ["localize", world.map_dir, "--dataset", world.dataset, "--format", "7scenes"]
    argv += ["--out", tmp_path / "poses.txt", "--no-refine", "--limit", "1"]
    code = (
        "import sys\nfrom logs import cli\n"
        f"rc = cli.main({[str(a) for a in argv]!r})\n"
        "import logs.distributed, logs.executor\n"
        "assert rc == 0, rc\nassert 'ray' not in sys.modules, 'ray was imported'\nprint('ok')\n"
    )
    done = run_python(code, tmp_path)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr
    assert (tmp_path / "poses.txt").is_file()


@pytest.mark.parametrize("command", ["localize", "map"])
def test_ray_option_without_ray_says_how_to_install_it(world, tmp_path, command):
    if command == "localize":
        argv = ["localize", world.map_dir, "--dataset", world.dataset, "--format", "7scenes"]
        argv += ["--out", tmp_path / "poses.txt", "--ray"]
    else:
        argv = ["map", world.dataset, "--format", "7scenes", "--out", tmp_path / "map", "--ray"]
    code = (
        "import sys\nsys.modules['ray'] = None  # as if Ray were not installed\nfrom logs import cli\n"
        f"sys.exit(cli.main({[str(a) for a in argv]!r}))\n"
    )
    done = run_python(code, tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith(f"logs {command}: error: ")
        and "pip install '.[ray]'" in lines[0]
    )
    assert not any(tmp_path.iterdir())  # nothing written
