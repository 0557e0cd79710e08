"""Collect per-query evidence and true errors for fitting the confidence model (not a test).

Localizes, through `Localizer.localize_frame` (as `logs localize` does), every frame of the map's dataset that
is not a mapping frame, and each of them mirrored left-right (a scene the map has not seen: its poses are
wrong when PnP finds one). One JSON line per query: name, variant ("query" or "mirrored"), half
("validation" / "report" as `bench_localize.query_half`, "extra" for non-query frames), status, the evidence,
and the error against the ground truth. The model is fitted on validation + extra + mirrored lines only
(`scripts/fit_confidence.py`); the report half is kept for evaluation.

    python scripts/collect_evidence.py MAP_DIR --out evidence.jsonl [--limit N] [--no-mirror]
        [--other-scene IMAGES_DIR]

``--other-scene DIR`` localizes every image of DIR (photos of another place, resized to the query camera)
instead of the map's queries: variant "other scene", wrong by construction like the mirrored ones.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from bench_localize import query_half

from logs.datasets import load_dataset, select_split
from logs.datasets.base import Frame
from logs.evaluate import pose_errors
from logs.fileio import write_text
from logs.localize import Localizer


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("map_dir", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--limit", type=int)
    parser.add_argument("--no-mirror", action="store_true")
    parser.add_argument("--other-scene", type=Path)
    args = parser.parse_args()
    localizer = Localizer(args.map_dir)
    info = localizer.info
    dataset = load_dataset(info.dataset_path, info.dataset_format, **info.dataset_options)
    mapped = {v.name for v in info.mapping}
    _, queries = select_split(dataset)
    query_names = [f.name for f in queries if f.name not in mapped]
    halves = {name: query_half(name, i) for i, name in enumerate(query_names)}
    frames = [f for f in dataset.frames if f.name not in mapped][: args.limit]
    lines = []
    if args.other_scene is not None:
        other_scene(localizer, frames[0], args.other_scene, args.out)
        return
    with tempfile.TemporaryDirectory() as tmp:
        for k, frame in enumerate(frames):
            variants = [("query", frame)]
            if not args.no_mirror:
                image = cv2.imread(str(frame.image_path), cv2.IMREAD_UNCHANGED)
                path = Path(tmp) / f"{k}.png"
                cv2.imwrite(str(path), np.ascontiguousarray(image[:, ::-1]))
                i = frame.intrinsics
                mirrored = replace(i, cx=i.width - i.cx)
                variants.append(
                    ("mirrored", replace(frame, image_path=path, intrinsics=mirrored, depth_path=None))
                )
            for variant, f in variants:
                result = localizer.localize_frame(f)
                row = {
                    "name": frame.name,
                    "variant": variant,
                    "half": halves.get(frame.name, "extra") if variant == "query" else "mirrored",
                    "status": result.status,
                    "reason": result.reason,
                    "evidence": None if result.evidence is None else result.evidence.to_dict(),
                }
                if result.cam_from_world is not None:
                    t_err, r_err = pose_errors(result.cam_from_world, frame.cam_from_world)
                    row |= {"t_err": t_err, "r_err": r_err}
                lines.append(json.dumps(row))
                print(
                    f"{k + 1}/{len(frames)} {variant} {frame.name} {result.status} {row.get('t_err')}",
                    flush=True,
                )
            write_text(args.out, "\n".join(lines) + "\n")


def other_scene(localizer: Localizer, like: Frame, folder: Path, out: Path) -> None:
    """Localize each image of ``folder`` resized to the camera of the query ``like`` (its pose: unknown)."""
    lines = []
    size = (like.intrinsics.width, like.intrinsics.height)
    with tempfile.TemporaryDirectory() as tmp:
        for k, source in enumerate(sorted(folder.iterdir())):
            image = cv2.imread(str(source))
            if image is None:
                continue
            path = Path(tmp) / f"{k}.png"
            cv2.imwrite(str(path), cv2.resize(image, size, interpolation=cv2.INTER_AREA))
            result = localizer.localize_frame(replace(like, image_path=path, depth_path=None))
            row = {
                "name": source.name,
                "variant": "other scene",
                "half": "mirrored",  # fitted on, like the mirrored queries
                "status": result.status,
                "reason": result.reason,
                "evidence": None if result.evidence is None else result.evidence.to_dict(),
                "t_err": float("inf"),
                "r_err": float("inf"),
            }
            lines.append(json.dumps(row))
            print(f"{k + 1} other scene {source.name} {result.status}", flush=True)
            write_text(out, "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
