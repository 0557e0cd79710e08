"""Are the redkitchen ground-truth poses consistent with the colour images' own geometry? (not a test)

No depth enters here. For pairs of frames `gap` apart, the product's SIFT (`features.extract_sift`, COLMAP's)
is matched (`match_mutual_nn`), and the matches that fit a fundamental matrix to 1 px (OpenCV's RANSAC, which
knows no pose) are kept. Each kept match is then scored by its Sampson distance, in pixels, under two
epipolar geometries:
- the pair's **own** essential matrix (five-point RANSAC at 1 px on the same matches, the colour intrinsics):
  how well the matches fit any rigid motion, the matches' own noise;
- the **given poses'** (`cam_from_world` of the two frames, the same intrinsics): how well the ground truth
  explains them.
If the given poses were consistent with the images, both would be about equal at every gap. With `--offset`,
a constant rigid offset `T` (the colour camera in the frame of the given poses: `T · cam_from_world`, which a
colour camera mounted beside the tracked depth camera would need) is fitted to all the matches (Huber,
SciPy's least squares on the Sampson distances), and the given poses' column is scored again with it, and on
each half of the sequence alone: a real rig offset would lower the distances and come out the same on both
halves.

    python scripts/epipolar_consistency.py [--gaps 10 20 50 100] [--offset]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from logs.datasets import load_dataset
from logs.features import extract_sift, match_mutual_nn, read_grey
from logs.geometry import exp_so3, invert, make_pose, skew
from logs.sfm import sampson_distance

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


def fundamental_of(cam2_from_cam1: np.ndarray, k_inv: np.ndarray) -> np.ndarray:
    return k_inv.T @ skew(cam2_from_cam1[:3, 3]) @ cam2_from_cam1[:3, :3] @ k_inv


def offset_pose(x: np.ndarray) -> np.ndarray:
    return make_pose(exp_so3(x[3:]), x[:3])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--gaps", type=int, nargs="+", default=[10, 20, 50, 100], help="in frame numbers")
    parser.add_argument("--offset", action="store_true", help="also fit a constant colour-from-given offset")
    args = parser.parse_args()
    dataset = load_dataset(args.data, "7scenes")
    frames = sorted(dataset.frames, key=lambda f: f.name)
    numbers = {int(f.name.split("-")[1]): n for n, f in enumerate(frames)}
    intr = frames[0].intrinsics
    k = intr.matrix()
    k_inv = np.linalg.inv(k)
    features = [extract_sift(read_grey(f.image_path)) for f in frames]

    pairs: list[tuple[int, int, int, np.ndarray, np.ndarray]] = []  # (gap, i, j, x_i, x_j)
    for gap in args.gaps:
        for number, i in numbers.items():
            j = numbers.get(number + gap)
            if j is None:
                continue
            matches = match_mutual_nn(features[i].descriptors, features[j].descriptors)
            x_i = features[i].keypoints[matches[:, 0]].astype(np.float64)
            x_j = features[j].keypoints[matches[:, 1]].astype(np.float64)
            if len(matches) < 30:
                continue
            _, inliers = cv2.findFundamentalMat(x_i, x_j, cv2.FM_RANSAC, 1.0, 0.999)
            if inliers is None or inliers.sum() < 30:
                continue
            keep = inliers.ravel().astype(bool)
            pairs.append((gap, i, j, x_i[keep], x_j[keep]))
    poses = [f.cam_from_world for f in frames]

    def given(offset: np.ndarray, chosen: list[tuple[int, int, int, np.ndarray, np.ndarray]]) -> np.ndarray:
        t, t_inv = offset_pose(offset), invert(offset_pose(offset))
        return np.concatenate(
            [
                sampson_distance(fundamental_of(t @ poses[j] @ invert(poses[i]) @ t_inv, k_inv), x_i, x_j)
                for _, i, j, x_i, x_j in chosen
            ]
        )

    def fit(chosen: list[tuple[int, int, int, np.ndarray, np.ndarray]]) -> np.ndarray:
        scale = [0.01] * 3 + [0.003] * 3
        return least_squares(
            lambda x: given(x, chosen), np.zeros(6), loss="huber", f_scale=1.0, x_scale=scale, diff_step=1e-4
        ).x

    offset = fit(pairs) if args.offset else None
    print(
        "| frames apart | pairs | matches | own essential matrix | given poses | given poses, fitted offset |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for gap in args.gaps:
        chosen = [p for p in pairs if p[0] == gap]
        own = []
        for _, _, _, x_i, x_j in chosen:
            try:
                essential, _ = cv2.findEssentialMat(x_i, x_j, k, cv2.RANSAC, 0.999, 1.0)
            except cv2.error:  # a degenerate sample in OpenCV's five-point solver
                continue
            if essential is not None and essential.shape == (3, 3):
                own.append(sampson_distance(k_inv.T @ essential @ k_inv, x_i, x_j))
        with_offset = f"{np.median(given(offset, chosen)):.2f} px" if offset is not None else "–"
        print(
            f"| {gap} | {len(chosen)} | {sum(len(p[3]) for p in chosen)} | {np.median(np.concatenate(own)):.2f} px "
            f"| {np.median(given(np.zeros(6), chosen)):.2f} px | {with_offset} |"
        )
    if offset is not None:
        half = len(frames) // 2
        halves = {
            "all pairs": offset,
            "first half": fit([p for p in pairs if p[2] < half]),
            "second half": fit([p for p in pairs if p[1] >= half]),
        }
        for name, x in halves.items():
            print(
                f"fitted offset, {name}: translation {np.round(100 * x[:3], 2)} cm, rotation "
                f"{np.round(np.degrees(x[3:]), 2)}°"
            )


if __name__ == "__main__":
    main()
