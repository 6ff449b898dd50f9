"""Paired bootstrap of the F1 difference between matchers scored on the same homography pairs (README "SAM-RootSIFT:
r7 trained on"): the pairs are resampled with replacement, the same draw for every report, and F1 is computed as
`samcli eval homography` computes it (F1 of the mean precision and mean recall over pairs, sam.eval.metrics).

    python tools/paired_bootstrap.py BASE.json OTHER.json [OTHER.json ...] [--draws 4000] [--seed 0]
    python tools/paired_bootstrap.py A_set1.json,A_set2.json B_set1.json,B_set2.json   # the sets' pairs pooled

Prints BASE's F1 and bootstrap standard deviation, then each OTHER's F1 difference to BASE with its 95 % interval.
Reports joined by commas are pooled: their pairs count as one set, as if one pair file held them all.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sam.eval.metrics import f1_score, pair_precision_recall


def report_precision_recall(reports: str) -> tuple[np.ndarray, list]:
    """[n_pairs, 2] precision and recall of each pair of one eval homography report, or of several joined by commas
    (their pairs pooled), and what identifies the pairs (pair file and pair name of each)."""
    pr, ids = [], []
    for report in reports.split(","):
        doc = json.loads(Path(report).read_text())
        pr += [pair_precision_recall(p) for p in doc["per_pair"]]
        ids += [(doc["data"], p["pair"]) for p in doc["per_pair"]]
    return np.asarray(pr, dtype=float), ids


def f1_of_means(pr: np.ndarray) -> np.ndarray:
    """F1 (percent) of mean precision and mean recall over the second-to-last axis: [..., n, 2] -> [...]."""
    means = pr.mean(-2).reshape(-1, 2)
    return np.array([100 * f1_score(p, r) for p, r in means]).reshape(pr.shape[:-2])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base", help="report, or reports joined by commas")
    ap.add_argument("others", nargs="+")
    ap.add_argument("--draws", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        reports = [report_precision_recall(path) for path in (a.base, *a.others)]
    except (OSError, ValueError, KeyError, TypeError) as e:  # missing file, not JSON, not a homography report
        print(f"error: cannot read an eval homography report: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    (base, pairs), others = reports[0], reports[1:]
    idx = np.random.default_rng(a.seed).integers(0, len(base), (a.draws, len(base)))
    boot = f1_of_means(base[idx])
    print(f"{a.base}: F1 {f1_of_means(base):.1f}, bootstrap sd {boot.std():.2f} ({len(base)} pairs, {a.draws} draws)")
    for path, (other, other_pairs) in zip(a.others, others):
        if other_pairs != pairs:
            print(f"error: {path} is not scored on the same pairs as {a.base}", file=sys.stderr)
            return 2
        diff = f1_of_means(other[idx]) - boot
        lo, hi = np.percentile(diff, [2.5, 97.5])
        print(f"{path}: {f1_of_means(other) - f1_of_means(base):+.1f} F1, 95 % interval [{lo:+.1f}, {hi:+.1f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
