"""Are the redkitchen colour frames photo-consistent under their ground-truth poses? (not a test)

For pairs of frames `gap` frames apart, the reference frame's sensor depth (registered onto its colour grid) is
placed with its ground-truth pose and projected into the other frame with that frame's pose; the other frame's
grey image, sampled there, is compared with the reference's by zero-mean NCC over 7×7 windows (the plane
sweep's cost, at the 320×240 of mapping), averaged over the pixels that land inside the other image and are
textured. The same is then done with the other frame's pose moved by every offset of a small grid (translation
±2 cm in 1 cm steps along each axis, then rotation ±0.6° in 0.3° steps about each axis): if the given poses
were consistent with the images to well under a centimetre, the given pose would score best. What the grid
finds is a lower bound on how far the poses are from photo-consistency (a grid of 1 cm, one kind of offset at
a time), the bound any photometric method on these data (multi-view stereo, a map trained on the views,
photometric refinement of a query) works under. Reported per gap, median over the pairs.

    python scripts/photo_consistency.py [--gaps 10 20 40 100] [--json OUT]
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import cv2
import numpy as np

from logs.datasets import load_dataset
from logs.datasets.base import Intrinsics
from logs.datasets.images import load_frame
from logs.geometry import perturb

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
WINDOW = 7
MIN_STD = 0.01  # grey standard deviation of a window below which it counts as untextured


def grey(rgb: np.ndarray) -> np.ndarray:
    return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]).astype(np.float32)


def local_ncc(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel zero-mean NCC of `a` and `b` over WINDOW×WINDOW windows, and `a`'s window std."""
    size = (WINDOW, WINDOW)
    mean_a, mean_b = cv2.blur(a, size), cv2.blur(b, size)
    var_a = cv2.blur(a * a, size) - mean_a * mean_a
    var_b = cv2.blur(b * b, size) - mean_b * mean_b
    cov = cv2.blur(a * b, size) - mean_a * mean_b
    return cov / np.sqrt(np.maximum(var_a * var_b, 1e-12)), np.sqrt(np.maximum(var_a, 0.0))


def score(
    grey_ref: np.ndarray,
    points_ref: np.ndarray,
    valid: np.ndarray,
    grey_src: np.ndarray,
    k_src: Intrinsics,
    src_from_ref: np.ndarray,
) -> float:
    """Mean NCC of the reference against the source sampled where the reference's points project."""
    h, w = grey_ref.shape
    p = points_ref @ src_from_ref[:3, :3].T + src_from_ref[:3, 3]
    z = np.where(p[..., 2] > 1e-6, p[..., 2], 1e-6)
    # Pixel centres are at +0.5 in these intrinsics; cv2.remap samples with centres at integers.
    u = (k_src.fx * p[..., 0] / z + k_src.cx - 0.5).astype(np.float32)
    v = (k_src.fy * p[..., 1] / z + k_src.cy - 0.5).astype(np.float32)
    warped = cv2.remap(grey_src, u, v, cv2.INTER_LINEAR, borderValue=0.0)
    ncc, std = local_ncc(grey_ref, warped)
    margin = WINDOW // 2 + 1
    inside = (
        valid & (p[..., 2] > 0) & (u > margin) & (v > margin) & (u < w - 1 - margin) & (v < h - 1 - margin)
    )
    textured = inside & (std > MIN_STD)
    return float(ncc[textured].mean()) if textured.sum() > 500 else float("nan")


def offsets() -> list[np.ndarray]:
    """Tangent offsets [ρ; φ] of the grid: translations, then rotations (the zero offset first)."""
    grid = [np.zeros(6)]
    for t in itertools.product((-0.02, -0.01, 0.0, 0.01, 0.02), repeat=3):
        if any(t):
            grid.append(np.r_[t, 0.0, 0.0, 0.0])  # 124 of them
    for r in itertools.product(np.radians([-0.6, -0.3, 0.0, 0.3, 0.6]), repeat=3):
        if any(r):
            grid.append(np.r_[0.0, 0.0, 0.0, r])
    return grid


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--gaps", type=int, nargs="+", default=[10, 20, 40, 100])
    parser.add_argument("--starts", type=int, nargs="+", default=list(range(0, 900, 100)))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    by_name = {f.name: f for f in load_dataset(args.data, "7scenes").frames}
    grid = offsets()
    results: dict[int, list[dict]] = {}
    for gap in args.gaps:
        for start in args.starts:
            ref, src = by_name[f"frame-{start:06d}"], by_name[f"frame-{start + gap:06d}"]
            rgb_ref, depth_ref, k_ref = load_frame(ref, downscale=2.0)
            rgb_src, _, k_src = load_frame(src, downscale=2.0)
            assert depth_ref is not None
            h, w = depth_ref.shape
            v, u = np.mgrid[0:h, 0:w].astype(np.float64)
            points = np.stack(
                [
                    (u + 0.5 - k_ref.cx) / k_ref.fx * depth_ref,
                    (v + 0.5 - k_ref.cy) / k_ref.fy * depth_ref,
                    depth_ref,
                ],
                axis=-1,
            )
            world_from_ref = np.linalg.inv(ref.cam_from_world)
            g_ref, g_src = grey(rgb_ref), grey(rgb_src)
            scores = [
                score(
                    g_ref,
                    points,
                    depth_ref > 0,
                    g_src,
                    k_src,
                    perturb(src.cam_from_world, d) @ world_from_ref,
                )
                for d in grid
            ]
            n_t = 1 + 124  # the zero offset, then the translations, then the rotations
            best_t = int(np.nanargmax(scores[:n_t]))
            best_r = int(np.nanargmax([scores[0], *scores[n_t:]]))
            best_r = 0 if best_r == 0 else n_t + best_r - 1
            row = {
                "pair": [ref.name, src.name],
                "ncc_given": scores[0],
                "ncc_best_translation": scores[best_t],
                "best_translation_cm": float(np.linalg.norm(grid[best_t][:3]) * 100),
                "ncc_best_rotation": scores[best_r],
                "best_rotation_deg": float(np.degrees(np.linalg.norm(grid[best_r][3:]))),
            }
            results.setdefault(gap, []).append(row)
            print(gap, row, flush=True)
    print(
        "\n| frames apart | pairs | NCC at the given poses | best translation offset: NCC, size | "
        "best rotation offset: NCC, size | given pose best of both grids |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for gap, rows in results.items():

        def med(key: str, rows: list[dict] = rows) -> float:
            return float(np.nanmedian([r[key] for r in rows]))

        zero = sum(r["best_translation_cm"] == 0 and r["best_rotation_deg"] == 0 for r in rows)
        print(
            f"| {gap} | {len(rows)} | {med('ncc_given'):.3f} | {med('ncc_best_translation'):.3f}, "
            f"{med('best_translation_cm'):.1f} cm | {med('ncc_best_rotation'):.3f}, {med('best_rotation_deg'):.2f}° "
            f"| {zero} of {len(rows)} |"
        )
    if args.json:
        args.json.write_text(json.dumps({str(k): v for k, v in results.items()}, indent=1))


if __name__ == "__main__":
    main()
