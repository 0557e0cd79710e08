"""A plain folder of images: pycolmap's incremental SfM gives poses that agree with the ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from redkitchen_frames import AVAILABLE, MISSING_REASON, half_size_frame

from logs.datasets import load_dataset
from logs.evaluate import pose_errors

pytestmark = pytest.mark.skipif(not AVAILABLE, reason=MISSING_REASON)


def test_unposed_folder_is_reconstructed_with_consistent_relative_rotations(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    truth = {}
    for i in range(0, 160, 10):
        frame = half_size_frame(i, images)
        truth[frame.name] = frame.cam_from_world
    dataset = load_dataset(images, "images")
    assert len(dataset.frames) >= 12, dataset.extra["unregistered"]
    assert (images / ".logs_cache" / "sfm" / "sparse" / "images.bin").is_file()
    estimated = {f.name: f.cam_from_world for f in dataset.frames}
    ref = sorted(estimated)[0]
    for name, pose in estimated.items():
        # COLMAP's frame is arbitrary: compare rotations relative to the first image. The focal length is
        # self-calibrated (about 248 px against the true 262.5), which costs a few degrees; a convention error
        # (axes, inverse pose) would cost tens.
        rel_est = pose @ np.linalg.inv(estimated[ref])
        rel_gt = truth[name] @ np.linalg.inv(truth[ref])
        rel_est[:3, 3] = rel_gt[:3, 3] = 0.0
        assert pose_errors(rel_est, rel_gt)[1] < 5.0, name
    # A second load reuses the cached reconstruction.
    again = load_dataset(images, "images")
    assert [f.name for f in again.frames] == [f.name for f in dataset.frames]
