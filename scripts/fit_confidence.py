"""Fit the confidence model of `logs.confidence` on collected evidence (not a test).

Reads the JSON lines of `scripts/collect_evidence.py` (one or more files), fits a logistic regression
(L2-regularised, Newton's method) of "within 5 cm and 5°" on `logs.confidence.features` using the FIT lines only
(validation half, extra frames, mirrored queries: a mirrored query's pose is wrong by construction), picks the
`ok` threshold on them, and reports the flag's precision / recall on the report half, which took no part.

    python scripts/fit_confidence.py evidence-10.jsonl evidence-50.jsonl [--l2 1.0]
    python scripts/fit_confidence.py evidence-50.jsonl --shipped

``--shipped`` fits nothing: it reports the flag of the model logs ships (`logs.confidence.WEIGHTS`, `BIAS`,
`DEFAULT_MIN_CONFIDENCE`) on each half of each file, e.g. on a map it was not fitted on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from logs.confidence import BIAS, DEFAULT_MIN_CONFIDENCE, FEATURE_NAMES, WEIGHTS, Evidence, features

GOOD = (0.05, 5.0)  # metres, degrees
GROSS = (0.25, 5.0)


def load(paths: list[Path]) -> list[dict]:
    """The posed rows (a pose and its evidence, whatever its status). A mirrored query of a report-half frame
    is a report row too: the report half takes no part in the fit in any form."""
    rows = []
    for path in paths:
        lines = [json.loads(line) for line in path.read_text().splitlines()]
        half_of = {r["name"]: r["half"] for r in lines if r["variant"] == "query"}
        for row in lines:
            if row["variant"] == "mirrored" and half_of.get(row["name"]) == "report":
                row["half"] = "report"
            if row.get("evidence") and row.get("t_err") is not None:
                ev = {k: (float("nan") if v is None else v) for k, v in row["evidence"].items()}
                row["x"] = features(Evidence(**ev))
                mirrored = row["variant"] in ("mirrored", "other scene")
                row["good"] = (not mirrored) and row["t_err"] < GOOD[0] and row["r_err"] < GOOD[1]
                row["gross"] = mirrored or row["t_err"] > GROSS[0] or row["r_err"] > GROSS[1]
                row["file"] = path.name
                rows.append(row)
    return rows


def fit(x: np.ndarray, y: np.ndarray, l2: float) -> np.ndarray:
    """Weights [bias, w...] of a logistic regression by Newton's method (features standardised outside)."""
    a = np.hstack([np.ones((len(x), 1)), x])
    w = np.zeros(a.shape[1])
    penalty = np.diag([0.0] + [l2] * x.shape[1])
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-a @ w))
        grad = a.T @ (p - y) + penalty @ w
        hess = a.T @ (a * (p * (1 - p))[:, None]) + penalty
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w


def report(rows: list[dict], conf: np.ndarray, threshold: float, label: str) -> None:
    ok = conf >= threshold
    good = np.array([r["good"] for r in rows])
    gross = np.array([r["gross"] for r in rows])
    high = conf >= 0.9
    print(
        f"{label}: {len(rows)} posed queries, good {good.sum()}, gross {gross.sum()}; ok {ok.sum()}: "
        f"gross among ok {int((ok & gross).sum())}, good kept {good[ok].sum()}/{good.sum()} "
        f"({100 * good[ok].sum() / max(good.sum(), 1):.1f} %), precision {100 * good[ok].mean() if ok.any() else float('nan'):.1f} %, "
        f"conf>=0.9: {high.sum()} ({100 * good[high].mean() if high.any() else float('nan'):.1f} % good)"
    )


def confidences(rows: list[dict], weights: np.ndarray, bias: float) -> np.ndarray:
    """The logistic model's confidence of each row."""
    xs = np.array([r["x"] for r in rows])
    return 1.0 / (1.0 + np.exp(-(xs @ weights + bias)))


def shipped(rows: list[dict]) -> None:
    """The shipped model's flag on every half of every file."""
    weights = np.array(WEIGHTS)
    for name in sorted({r["file"] for r in rows}):
        for half in ("validation", "report", "extra", "mirrored"):
            sel = [r for r in rows if r["file"] == name and r["half"] == half]
            if sel:
                report(sel, confidences(sel, weights, BIAS), DEFAULT_MIN_CONFIDENCE, f"{name}, {half}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("evidence", type=Path, nargs="+")
    parser.add_argument("--l2", type=float, default=1.0)
    parser.add_argument(
        "--drop",
        action="append",
        default=[],
        choices=FEATURE_NAMES,
        help="leave a feature out (weight 0), e.g. one whose fitted sign contradicts what it measures",
    )
    parser.add_argument("--shipped", action="store_true", help="evaluate the shipped model; fit nothing")
    args = parser.parse_args()
    rows = load(args.evidence)
    if args.shipped:
        shipped(rows)
        return
    fit_rows = [r for r in rows if r["half"] in ("validation", "extra", "mirrored")]
    report_rows = [r for r in rows if r["half"] == "report"]
    used = [i for i, name in enumerate(FEATURE_NAMES) if name not in args.drop]
    x = np.array([r["x"] for r in fit_rows])[:, used]
    y = np.array([r["good"] for r in fit_rows], dtype=float)
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
    w = fit((x - mean) / scale, y, args.l2)
    # Back to raw features: z = b + sum w_i (x_i - m_i) / s_i; dropped features weigh 0.
    weights = np.zeros(len(FEATURE_NAMES))
    weights[used] = w[1:] / scale
    bias = w[0] - float(weights[used] @ mean)
    print("FEATURES =", FEATURE_NAMES)
    print("WEIGHTS =", [round(float(v), 4) for v in weights])
    print("BIAS =", round(float(bias), 4))

    conf_fit = confidences(fit_rows, weights, bias)
    gross = np.array([r["gross"] for r in fit_rows])
    # The lowest threshold above every gross error of the fit data (with a margin), at least 0.5.
    threshold = max(0.5, float(conf_fit[gross].max()) + 0.02) if gross.any() else 0.5
    print(f"threshold = {threshold:.3f}")
    report(fit_rows, conf_fit, threshold, "fit (validation + extra + mirrored)")
    if report_rows:
        report(report_rows, confidences(report_rows, weights, bias), threshold, "report half")
    for name in sorted({r["file"] for r in rows}):
        sel = [r for r in report_rows if r["file"] == name]
        if sel:
            report(sel, confidences(sel, weights, bias), threshold, f"report half, {name}")


if __name__ == "__main__":
    main()
