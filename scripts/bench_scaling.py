"""The rendering scaling table of docs/benchmarks.md (a benchmark, not a test): one `python -m logs bench`
process per cell — the synthetic frustum scene of N Gaussians (SH degree 3, depth 2–6), the field of view fixed
(fx = 0.78 W) — at each size and thread count, with the peak resident memory of the process
(`/usr/bin/time -f %M`, the scene's generation included). Prints a Markdown table; `--json` keeps every cell.

    python scripts/bench_scaling.py [--counts 10000,100000,300000,1000000]
        [--sizes 320x240,640x480,1280x720] [--threads 1,2] [--runs 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def run_cell(n: int, width: int, height: int, threads: int, runs: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out, rss = Path(tmp) / "bench.json", Path(tmp) / "rss"
        command = ["/usr/bin/time", "-f", "%M", "-o", str(rss), sys.executable, "-m", "logs", "bench"]
        command += ["--synthetic", str(n), "--width", str(width), "--height", str(height)]
        command += ["--fx", str(0.78 * width), "--sh-degree", "3", "--threads", str(threads)]
        command += ["--runs", str(runs), "--json", str(out)]
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
        cell = json.loads(out.read_text())
        cell["peak_rss_mib"] = int(rss.read_text().split()[-1]) / 1024
    return cell


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--counts", default="10000,100000,300000,1000000")
    parser.add_argument("--sizes", default="320x240,640x480,1280x720")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    threads = [int(t) for t in args.threads.split(",")]

    cells = []
    print(f"milliseconds with {' / '.join(map(str, threads))} threads; peak RSS with {threads[-1]}")
    print(
        "| N | size | forward | + full backward | + pose-only backward | Gauss-Newton iteration | peak RSS (MiB) |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|")
    for n in counts:
        for width, height in sizes:
            row = [run_cell(n, width, height, t, args.runs) for t in threads]
            cells += row

            def times(key: str, row: list[dict] = row) -> str:
                return " / ".join(f"{c[key]:.1f}" for c in row)

            gn = " / ".join(f"{c['refine_iteration_ms']['gauss-newton']:.1f}" for c in row)
            print(
                f"| {n // 1000}k | {width}×{height} | {times('forward_ms')} | {times('backward_ms')} | "
                f"{times('pose_backward_ms')} | {gn} | {row[-1]['peak_rss_mib']:.0f} |",
                flush=True,
            )
    if args.json is not None:
        args.json.write_text(json.dumps(cells, indent=1))


if __name__ == "__main__":
    main()
