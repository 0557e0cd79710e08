"""select_split rules and the image/depth loaders, on in-memory datasets and tiny files in tmp_path."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from logs.datasets import Dataset, Frame, Intrinsics, select_split
from logs.datasets.images import (
    load_depth,
    load_frame,
    load_frame_depth,
    load_rgb,
    register_depth,
    strip_image_suffix,
)
from logs.errors import DatasetError, InputError

INTR = Intrinsics(10.0, 10.0, 4.0, 3.0, 8, 6)


def make_dataset(names: list[str], train: list[str] | None = None, test: list[str] | None = None) -> Dataset:
    frames = [Frame(n, Path(f"/nowhere/{n}.png"), INTR, np.eye(4)) for n in names]
    return Dataset(Path("/nowhere"), "test", frames, train, test)


def names(frames: list[Frame]) -> list[str]:
    return [f.name for f in frames]


def redkitchen_like() -> Dataset:
    """100 frames numbered 0, 10, ..., 990, split: number % 20 == 0 maps (as the flat 7-Scenes reader)."""
    all_names = [f"frame-{10 * i:06d}" for i in range(100)]
    return make_dataset(all_names[::-1], all_names[::2], all_names[1::2])  # frames deliberately unsorted


def test_no_option_uses_official_split_else_all() -> None:
    mapping, queries = select_split(redkitchen_like())
    assert len(mapping) == 50 and len(queries) == 50
    assert names(mapping)[:2] == ["frame-000000", "frame-000020"] and names(queries)[0] == "frame-000010"
    mapping, queries = select_split(make_dataset(["b", "a", "c"]))
    assert names(mapping) == ["a", "b", "c"] and queries == []


def test_train_every_and_count_pick_from_the_pool() -> None:
    ds = redkitchen_like()
    mapping, queries = select_split(ds, train_every=5)
    assert names(mapping) == [f"frame-{100 * k:06d}" for k in range(10)]
    assert len(queries) == 50  # the official test split stays the query set
    mapping, queries = select_split(ds, train_count=10)
    numbers = [int(n.split("-")[1]) for n in names(mapping)]
    assert numbers == [0, 100, 220, 320, 440, 540, 660, 760, 880, 980]
    assert len(queries) == 50
    assert len(select_split(ds, train_count=35)[0]) == 35
    assert names(select_split(ds, train_count=1)[0]) == ["frame-000000"]
    assert len(select_split(ds, train_count=50)[0]) == 50
    with pytest.raises(InputError, match="only 50 frames"):
        select_split(ds, train_count=51)
    with pytest.raises(InputError, match="train_every must be an integer >= 1"):
        select_split(ds, train_every=0)


def test_without_split_queries_are_the_rest() -> None:
    ds = make_dataset([f"f{i:02d}" for i in range(10)])
    mapping, queries = select_split(ds, train_every=3)
    assert names(mapping) == ["f00", "f03", "f06", "f09"]
    assert names(queries) == ["f01", "f02", "f04", "f05", "f07", "f08"]
    # Only a test split: the pool is the non-test frames.
    ds = make_dataset([f"f{i:02d}" for i in range(6)], test=["f00", "f03"])
    mapping, queries = select_split(ds)
    assert names(mapping) == ["f01", "f02", "f04", "f05"] and names(queries) == ["f00", "f03"]


def test_train_list(tmp_path: Path) -> None:
    ds = redkitchen_like()
    listing = tmp_path / "train.txt"
    listing.write_text(
        "# mapping frames\nframe-000020.color.jpg\n\nframe-000040  # trailing comment\n./frame-000010.color.png\n"
    )
    mapping, queries = select_split(ds, train_list=listing)
    assert names(mapping) == ["frame-000010", "frame-000020", "frame-000040"]
    assert "frame-000010" not in names(queries) and len(queries) == 49  # never both mapping and query
    listing.write_text("frame-000020\nframe-999999\nkitchen\n")
    with pytest.raises(InputError, match=r"2 name\(s\).*line 2: 'frame-999999', line 3: 'kitchen'"):
        select_split(ds, train_list=listing)
    with pytest.raises(FileNotFoundError, match="missing.txt"):
        select_split(ds, train_list=tmp_path / "missing.txt")


def test_at_most_one_option(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="at most one of"):
        select_split(redkitchen_like(), train_every=2, train_count=3)


def test_strip_image_suffix() -> None:
    assert strip_image_suffix("frame-000020.color.jpg") == "frame-000020"
    assert strip_image_suffix("./seq-01/frame-000000.color.png") == "seq-01/frame-000000"
    assert strip_image_suffix("IMG_4026.JPG") == "IMG_4026"
    assert strip_image_suffix("frame-000020") == "frame-000020"


def test_load_rgb_and_depth(tmp_path: Path) -> None:
    bgr = np.zeros((6, 8, 3), dtype=np.uint8)
    bgr[:, :, 2] = 255  # pure red in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    rgb = load_rgb(tmp_path / "c.png")
    assert rgb.shape == (6, 8, 3) and rgb.dtype == np.float32
    np.testing.assert_array_equal(rgb[0, 0], [1.0, 0.0, 0.0])
    assert load_rgb(tmp_path / "c.png", downscale=2).shape == (3, 4, 3)
    assert (INTR.scaled(0.5).width, INTR.scaled(0.5).height) == (4, 3)

    rgba = np.zeros((6, 8, 4), dtype=np.uint8)  # fully transparent: background shows
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    np.testing.assert_allclose(load_rgb(tmp_path / "a.png")[0, 0], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(load_rgb(tmp_path / "a.png", background=0.0)[0, 0], [0.0, 0.0, 0.0])

    raw = np.full((6, 8), 1250, dtype=np.uint16)
    raw[0, 0], raw[0, 1] = 0, 65535
    cv2.imwrite(str(tmp_path / "d.png"), raw)
    depth = load_depth(tmp_path / "d.png", depth_scale=1000.0)
    assert depth.dtype == np.float32 and depth.shape == (6, 8)
    assert depth[0, 0] == 0.0 and depth[0, 1] == 0.0 and depth[3, 3] == pytest.approx(1.25)
    small = load_depth(tmp_path / "d.png", depth_scale=1000.0, downscale=2)
    assert small.shape == (3, 4) and set(np.unique(small)) <= {0.0, np.float32(1.25)}  # never blended

    frame = Frame("c", tmp_path / "c.png", INTR, np.eye(4), depth_path=tmp_path / "d.png")
    rgb, depth, intr = load_frame(frame, downscale=2)
    assert rgb.shape == (3, 4, 3) and depth.shape == (3, 4) and intr == INTR.scaled(0.5)
    with pytest.raises(FileNotFoundError, match="nope.png"):
        load_rgb(tmp_path / "nope.png")


def step_depth(intr: Intrinsics) -> np.ndarray:
    """Depth a camera with `intr` sees of two fronto-parallel planes, split by the ray direction x/z = 0.2:
    1 m to the left of it, 2 m to the right (z depends on the ray only, so every camera sharing the optical
    centre sees the same depth along a ray)."""
    x = (np.arange(intr.width) + 0.5 - intr.cx) / intr.fx
    row = np.where(x < 0.2, 1.0, 2.0).astype(np.float32)
    return np.repeat(row[None, :], intr.height, axis=0)


def test_register_depth_resamples_onto_the_colour_grid(tmp_path: Path) -> None:
    color = Intrinsics(525.0, 525.0, 320.0, 240.0, 640, 480)
    depth_cam = Intrinsics(585.0, 585.0, 321.0, 239.0, 640, 480)
    registered = register_depth(step_depth(depth_cam), depth_cam, color)
    expected = step_depth(color)
    # The depth camera sees a narrower field: colour pixels whose ray leaves its image have no depth.
    x = (np.arange(640) + 0.5 - color.cx) / color.fx * depth_cam.fx + depth_cam.cx
    inside = (x >= 0) & (x < 640)
    assert np.all(registered[:, ~inside] == 0) and np.all(registered[240, inside] > 0)
    # Along every other ray the depth is the colour camera's; only the one column on the edge may differ.
    rows = (np.arange(480) + 0.5 - color.cy) / color.fy * depth_cam.fy + depth_cam.cy
    valid = np.outer((rows >= 0) & (rows < 480), inside)
    wrong = valid & (registered != expected)
    assert wrong.sum() <= 480 and np.all(np.abs(np.flatnonzero(wrong.any(axis=0)) - 320 - 0.2 * 525) <= 1)
    # Without registration the step would sit 0.2 * (585 - 525) = 12 px off.
    assert np.sum(step_depth(depth_cam) != expected) >= 12 * 480
    np.testing.assert_array_equal(register_depth(expected, color, color), expected)
    with pytest.raises(DatasetError, match="320x240 but its intrinsics say 640x480"):
        register_depth(np.zeros((240, 320), np.float32), depth_cam, color)

    cv2.imwrite(str(tmp_path / "d.png"), (step_depth(depth_cam) * 1000).astype(np.uint16))
    frame = Frame("d", tmp_path / "c.png", color, np.eye(4), tmp_path / "d.png", 1000.0, depth_cam)
    np.testing.assert_array_equal(load_frame_depth(frame), registered)
    half = load_frame_depth(frame, downscale=2)
    assert half.shape == (240, 320) and set(np.unique(half)) <= {0.0, 1.0, 2.0}
    small = Frame(
        "d", tmp_path / "c.png", color, np.eye(4), tmp_path / "d.png", 1000.0, depth_cam.scaled(0.5)
    )
    with pytest.raises(DatasetError, match="d.png: depth is 640x480 but its intrinsics say 320x240"):
        load_frame_depth(small)
