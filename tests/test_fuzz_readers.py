"""Property-based fuzzing of the readers of user files: pose files, name lists, COLMAP text models and
Gaussian PLYs. Whatever the bytes, a reader returns a result or raises one of logs' own errors (which the CLI
prints as one line) — never another exception, a panic or a hang (each example has a deadline). A bounded
number of examples keeps CI short; `HYPOTHESIS_PROFILE=long` runs many more.
"""

from __future__ import annotations

import os
import struct
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from logs import _core
from logs.datasets import load_dataset
from logs.datasets.split import read_name_list
from logs.errors import LogsError
from logs.geometry import rotmat_to_quat
from logs.poses import read_poses, write_poses

settings.register_profile(
    "ci",
    max_examples=120,
    deadline=timedelta(seconds=5),
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.register_profile("long", max_examples=5000, deadline=timedelta(seconds=5))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

ALLOWED = (LogsError, FileNotFoundError)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _numberish() -> st.SearchStrategy[str]:
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.integers(-(10**20), 10**20).map(str),
        st.sampled_from(["nan", "inf", "-0", "1e999", "0x10", "", "1,5", "١"]),
        st.text(max_size=4),
    )


def _line(fields: st.SearchStrategy[str], size: tuple[int, int]) -> st.SearchStrategy[str]:
    return st.lists(fields, min_size=size[0], max_size=size[1]).map(" ".join)


POSE_LINES = st.one_of(
    _line(_numberish(), (0, 10)),
    st.tuples(st.sampled_from(["a", "frame-1", "#c", "x y"]), _line(_numberish(), (7, 7))).map(" ".join),
    st.text(max_size=40),
)


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@given(lines=st.lists(POSE_LINES, max_size=8), junk=st.binary(max_size=16))
def test_pose_file_reader_returns_poses_or_a_logs_error(scratch, lines, junk):
    path = _write(scratch / "poses.txt", "\n".join(lines).encode("utf-8", "surrogatepass") + junk)
    try:
        poses = read_poses(path)
    except ALLOWED:
        return
    for name, pose in poses.items():
        assert pose.shape == (4, 4) and np.isfinite(pose).all(), name


@given(
    st.lists(
        st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
        min_size=1,
        max_size=5,
    )
)
def test_pose_files_round_trip(scratch, quats):
    from logs.geometry import pose_from_qt

    poses = {}
    for i, q in enumerate(quats):
        if np.linalg.norm(q) < 1e-3:
            continue
        poses[f"q{i}"] = pose_from_qt(np.array(q), np.array([i, -1.5 * i, 0.25]))
    if not poses:
        return
    write_poses(scratch / "rt.txt", poses)
    back = read_poses(scratch / "rt.txt")
    assert set(back) == set(poses)
    for name, pose in poses.items():
        np.testing.assert_allclose(back[name], pose, atol=1e-12)
        assert rotmat_to_quat(back[name][:3, :3])[0] >= 0


@given(
    data=st.one_of(
        st.binary(max_size=200), st.text(max_size=200).map(lambda t: t.encode("utf-8", "surrogatepass"))
    )
)
def test_name_list_reader_returns_names_or_a_logs_error(scratch, data):
    try:
        entries = read_name_list(_write(scratch / "names.txt", data))
    except ALLOWED:
        return
    assert all(isinstance(n, str) and n and isinstance(i, int) for i, n in entries)


CAMERA_LINES = st.one_of(
    st.tuples(
        st.sampled_from(["1", "2", "x", "-1"]),
        st.sampled_from(["PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "OPENCV", "FOO"]),
        _line(_numberish(), (0, 8)),
    ).map(" ".join),
    st.just("1 PINHOLE 64 48 50 50 32 24"),
    st.text(max_size=30),
)
IMAGE_LINES = st.one_of(
    st.tuples(
        st.sampled_from(["1", "2", "x"]),
        _line(_numberish(), (0, 8)),
        st.sampled_from(["1", "2", "x"]),
        st.sampled_from(["a.png", "b.png", "", "a b.png"]),
    ).map(" ".join),
    st.just("1 1 0 0 0 0 0 0 1 a.png"),
    st.just(""),
    _line(_numberish(), (0, 6)),
)


@given(
    cameras=st.lists(CAMERA_LINES, max_size=3),
    images=st.lists(IMAGE_LINES, max_size=4),
    points=st.lists(_line(_numberish(), (0, 10)), max_size=3),
)
def test_colmap_text_model_reader_returns_a_dataset_or_a_logs_error(scratch, cameras, images, points):
    import cv2

    root = scratch / "colmap"
    (root / "sparse").mkdir(parents=True, exist_ok=True)
    (root / "images").mkdir(exist_ok=True)
    if not (root / "images" / "a.png").exists():
        cv2.imwrite(str(root / "images" / "a.png"), np.zeros((48, 64, 3), np.uint8))
    for name, lines in (("cameras.txt", cameras), ("images.txt", images), ("points3D.txt", points)):
        (root / "sparse" / name).write_text(
            "\n".join(lines) + "\n", encoding="utf-8", errors="surrogateescape"
        )
    try:
        dataset = load_dataset(root, "colmap", undistort=False)
    except ALLOWED:
        return
    for frame in dataset.frames:
        assert np.isfinite(frame.cam_from_world).all()
        assert frame.intrinsics.fx > 0 and frame.intrinsics.fy > 0


def _valid_ply(encoding: str) -> bytes:
    gaussians = _core.Gaussians(
        np.array([[0.0, 0.0, 2.0], [0.5, -0.5, 3.0]]),
        np.full((2, 3), -3.0),
        np.array([[1.0, 0.0, 0.0, 0.0], [0.9, 0.1, 0.0, 0.0]]),
        np.array([0.0, 1.0]),
        np.zeros((2, 1, 3)),
    )
    props = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    props += ["scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    rows = []
    for i in range(2):
        rows.append(
            [*gaussians.means[i], 0, 0, 0, *gaussians.sh[i, 0], gaussians.raw_opacities[i]]
            + [*gaussians.log_scales[i], *gaussians.quats[i]]
        )
    header = f"ply\nformat {encoding} 1.0\nelement vertex 2\n" + "".join(
        f"property float {p}\n" for p in props
    )
    header += "end_header\n"
    if encoding == "ascii":
        return (header + "".join(" ".join(f"{v:g}" for v in r) + "\n" for r in rows)).encode()
    return header.encode() + b"".join(struct.pack("<17f", *r) for r in rows)


@given(
    encoding=st.sampled_from(["ascii", "binary_little_endian"]),
    edits=st.lists(
        st.tuples(
            st.floats(0, 1),
            st.sampled_from(["flip", "insert", "delete", "cut"]),
            st.binary(min_size=1, max_size=3),
        ),
        max_size=4,
    ),
)
def test_ply_reader_returns_gaussians_or_a_logs_error(scratch, encoding, edits):
    data = bytearray(_valid_ply(encoding))
    for where, how, payload in edits:
        at = min(int(where * len(data)), max(len(data) - 1, 0))
        if how == "flip" and data:
            data[at] ^= payload[0] or 1
        elif how == "insert":
            data[at:at] = payload
        elif how == "delete":
            del data[at : at + len(payload)]
        else:
            del data[at:]
    path = _write(scratch / "g.ply", bytes(data))
    try:
        gaussians = _core.Gaussians.load(path)
    except ALLOWED:
        return
    assert np.isfinite(gaussians.means).all() and np.isfinite(gaussians.quats).all()


@given(data=st.binary(max_size=300))
def test_ply_reader_on_arbitrary_bytes(scratch, data):
    try:
        _core.Gaussians.load(_write(scratch / "any.ply", b"ply\n" + data if data[:1] == b"p" else data))
    except ALLOWED:
        pass
