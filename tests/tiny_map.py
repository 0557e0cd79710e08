"""A tiny real map for the CLI tests: five redkitchen frames copied into a temporary folder (the data is not
copied into the repository) and a map of them trained for 30 iterations at 1/8 size (a few seconds)."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logs.mapping import MapConfig, build_map
from logs.poses import write_poses

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
AVAILABLE = DATA.is_dir()
MISSING_REASON = f"real test data missing: {DATA}"
FRAMES = [0, 10, 20, 30, 40]  # flat 7-Scenes split: 0, 20, 40 map, 10 and 30 are queries
QUERIES = ["frame-000010", "frame-000030"]


def copy_dataset(dst: Path, frames: list[int] = FRAMES) -> Path:
    dst.mkdir(parents=True)
    shutil.copy(DATA / "camera-intrinsics.txt", dst)
    for i in frames:
        for suffix in (".color.jpg", ".depth.png", ".pose.txt"):
            shutil.copy(DATA / f"frame-{i:06d}{suffix}", dst)
    return dst


@dataclass
class World:
    root: Path
    dataset: Path
    map_dir: Path
    poses: Path  # a pose file written by logs, for the queries

    def copy(self, what: Path, name: str) -> Path:
        dst = self.root / "copies" / name
        if what.is_dir():
            shutil.copytree(what, dst)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(what, dst)
        return dst


def make_world(root: Path, frames: list[int] = FRAMES) -> World:
    """``frames``: the redkitchen frame indices to copy (flat split: multiples of 20 map, the others are
    queries)."""
    dataset = copy_dataset(root / "dataset", frames)
    config = MapConfig(iterations=30, downscale=8, pseudo_views_per_pair=0, checkpoint_every=10)
    map_dir = root / "map"
    build_map(dataset, "7scenes", map_dir, config, split={}, dataset_options={})
    poses = root / "poses.txt"
    write_poses(poses, {f"frame-{i:06d}": np.eye(4) for i in frames if i % 20})
    return World(root, dataset, map_dir, poses)
