"""How consistent are the ground-truth poses and the sensor depth with each other? (not a test)

For every query of redkitchen (frames 10 mod 20), its sensor depth is placed in the world with its ground-truth
pose and aligned by point-to-plane ICP to the depth of a set of mapping frames, each placed with its own
ground-truth pose. The size of the correction ICP asks for is how far the data themselves disagree about the
query's pose: a map built from those mapping frames (whose geometry follows their poses and depth) cannot
agree with the query's ground truth better than that. Reported for the nearest mapping frames of the 10-frame
map (frames 0, 100, ..., 900) and of the 50-frame map (multiples of 20), median over the queries.

    python scripts/pose_consistency.py [--near 2] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from bench_localize import query_half
from scipy.spatial import cKDTree

from logs.datasets import load_dataset
from logs.datasets.base import Frame
from logs.datasets.images import load_frame_depth
from logs.geometry import rotation_angle

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


def cloud(frame: Frame, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """World points and normals of a frame's depth at every `stride`-th pixel (normals from the depth image's
    neighbours; pixels without a valid neighbourhood are dropped)."""
    depth = load_frame_depth(frame)
    k = frame.intrinsics
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u + 0.5 - k.cx) / k.fx * depth
    y = (v + 0.5 - k.cy) / k.fy * depth
    p = np.stack([x, y, depth], axis=-1)
    du = p[1:-1, 2:] - p[1:-1, :-2]
    dv = p[2:, 1:-1] - p[:-2, 1:-1]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    centre = p[1:-1, 1:-1]
    ok = (
        (centre[..., 2] > 0.3)
        & (centre[..., 2] < 4.0)
        & (norm[..., 0] > 0)
        & (np.abs(du[..., 2]) < 0.05)
        & (np.abs(dv[..., 2]) < 0.05)
        & (depth[2:, 1:-1] > 0)
        & (depth[:-2, 1:-1] > 0)
        & (depth[1:-1, 2:] > 0)
        & (depth[1:-1, :-2] > 0)
    )
    sel = np.zeros_like(ok)
    sel[::stride, ::stride] = True
    ok &= sel
    pts = centre[ok]
    nrm = n[ok] / norm[ok]
    world_from_cam = np.linalg.inv(frame.cam_from_world)
    r, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    return pts @ r.T + t, nrm @ r.T


def icp(src: np.ndarray, dst: np.ndarray, dst_n: np.ndarray, iterations: int = 30) -> np.ndarray:
    """The 4x4 world correction T (T·src ≈ dst) by point-to-plane ICP with a shrinking distance gate."""
    tree = cKDTree(dst)
    total = np.eye(4)
    cur = src.copy()
    gate = 0.10
    for it in range(iterations):
        dist, idx = tree.query(cur, distance_upper_bound=gate)
        ok = np.isfinite(dist)
        if ok.sum() < 100:
            break
        p, q, n = cur[ok], dst[idx[ok]], dst_n[idx[ok]]
        r = np.einsum("ij,ij->i", p - q, n)
        # Huber-like weights on the point-to-plane residual.
        s = max(np.median(np.abs(r)) * 1.4826, 1e-3)
        wgt = 1.0 / np.maximum(1.0, np.abs(r) / (1.5 * s))
        a = np.hstack([np.cross(p, n), n])
        x = np.linalg.solve((a * wgt[:, None]).T @ a + 1e-9 * np.eye(6), -(a * wgt[:, None]).T @ r)
        w, t = x[:3], x[3:]
        th = np.linalg.norm(w)
        k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        rot = (
            np.eye(3) + k
            if th < 1e-12
            else np.eye(3) + np.sin(th) / th * k + (1 - np.cos(th)) / th**2 * k @ k
        )
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = rot, t
        total = step @ total
        cur = cur @ rot.T + t
        if it == 9:
            gate = 0.05
        if it == 19:
            gate = 0.03
    return total


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--near", type=int, default=2, help="mapping frames nearest to the query in time")
    parser.add_argument("--json", type=Path, help="write per-query corrections (and ICP poses) here")
    args = parser.parse_args()
    ds = load_dataset(DATA, "7scenes")
    frames = {int(f.name.split("-")[1]): f for f in ds.frames}
    queries = sorted(i for i in frames if i % 20 == 10)
    sets = {
        "10-frame map": [i for i in frames if i % 100 == 0],
        "50-frame map": [i for i in frames if i % 20 == 0],
    }
    clouds: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def cloud_of(i: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
        key = i * 10 + stride
        if key not in clouds:
            clouds[key] = cloud(frames[i], stride)
        return clouds[key]

    out: dict[str, dict] = {}
    for set_name, mapping in sets.items():
        rows = []
        for n_q, q in enumerate(queries):
            near = sorted(mapping, key=lambda i: abs(i - q))[: args.near]
            dst = [cloud_of(i, 2) for i in near]
            dst_p = np.vstack([d[0] for d in dst])
            dst_n = np.vstack([d[1] for d in dst])
            src, _ = cloud_of(q, 4)
            corr = icp(src, dst_p, dst_n)
            # The query's pose as the mapping frames' depth says it is: cam_from_world · T⁻¹.
            cam_from_world = frames[q].cam_from_world
            fixed = cam_from_world @ np.linalg.inv(corr)
            dt = np.linalg.norm(np.linalg.inv(fixed)[:3, 3] - np.linalg.inv(cam_from_world)[:3, 3])
            dr = float(np.degrees(rotation_angle(fixed[:3, :3] @ cam_from_world[:3, :3].T)))
            rows.append(
                {
                    "query": q,
                    "near": near,
                    "t_cm": 100 * dt,
                    "r_deg": dr,
                    "half": query_half(frames[q].name, n_q),
                    "icp_cam_from_world": fixed.tolist(),
                }
            )
        t = np.array([r["t_cm"] for r in rows])
        rdeg = np.array([r["r_deg"] for r in rows])
        out[set_name] = {
            "median_t_cm": round(float(np.median(t)), 2),
            "median_r_deg": round(float(np.median(rdeg)), 2),
            "p90_t_cm": round(float(np.percentile(t, 90)), 2),
            "per_query": [
                {k: (round(v, 2) if isinstance(v, float) else v) for k, v in r.items()} for r in rows
            ],
        }
        print(set_name, json.dumps({k: v for k, v in out[set_name].items() if k != "per_query"}), flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
