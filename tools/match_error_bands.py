"""Where a capture set's wrong matches lie: the share of the stored matches in each band of symmetric reprojection
error (0-3 px counts as correct), their median score, and what the ground truth says of their first keypoint
(positive: a true partner within 3 px; ignored: the nearest 3-5 px away; unmatched: farther). Reads the files of
`samcli eval image-pairs` (features.h5, matches.h5); runs no network. docs/experiments.md "Capture pairs without the
ignore band".

    python tools/match_error_bands.py data/capture_val/hard runs/r12/hard.features.h5 runs/r12/hard.matches.h5 --theta 0.15
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

BANDS = ((0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 8), (8, float("inf")))
GT_LABELS = {"positive": lambda gt: gt >= 0, "ignored": lambda gt: gt == -2, "unmatched": lambda gt: gt == -1}


def error_bands(pair_set, features_path, matches_path, theta: float | None) -> list[dict]:
    """One row per band of BANDS: share of the matches (%), median score, GT of their keypoint 0 (%)."""
    from sam.eval.image_pairs import NEGATIVE_PX, POSITIVE_PX
    from sam.eval.metrics import matches_above, symmetric_match_errors
    from sam.geometry import homography_ground_truth
    from sam.io import hloc

    errors, scores, labels = [], [], []
    with hloc.open_h5(features_path) as ff, hloc.open_h5(matches_path) as fm:
        for n0, n1 in pair_set.pairs:
            kp0, kp1 = (hloc.read_feature_arrays(ff, n)["keypoints"].astype(np.float64) for n in (n0, n1))
            m0, s0 = hloc.read_matches(fm, n0, n1, len(kp0))
            m0 = matches_above(m0, s0, theta)
            H = pair_set.homographies[(n0, n1)]
            gt0, _ = homography_ground_truth(kp0, kp1, H, POSITIVE_PX, NEGATIVE_PX)
            matched = m0 >= 0
            errors.append(symmetric_match_errors(kp0, kp1, m0, H))
            scores.append(np.asarray(s0)[matched])
            labels.append(gt0[matched])
    e, s, g = (np.concatenate(a) for a in (errors, scores, labels))
    rows = []
    for lo, hi in BANDS:
        k = (e >= lo) & (e < hi)
        n = int(k.sum())
        row = {"band_px": f"{lo}-{hi:g}" if np.isfinite(hi) else f">{lo}", "matches": n,
               "share": 100.0 * n / max(len(e), 1), "median_score": float(np.median(s[k])) if n else float("nan")}
        row.update({name: 100.0 * float(np.mean(is_label(g[k]))) if n else float("nan")
                    for name, is_label in GT_LABELS.items()})
        rows.append(row)
    return rows


def main():
    from sam.eval.image_pairs import read_image_pair_set

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="capture set (samcli prepare capture-pairs)")
    ap.add_argument("features", help="features.h5 of eval image-pairs")
    ap.add_argument("matches", help="matches.h5 of eval image-pairs")
    ap.add_argument("--theta", type=float, default=None, help="count only the stored matches scored above it")
    args = ap.parse_args()
    try:
        rows = error_bands(read_image_pair_set(args.data), args.features, args.matches, args.theta)
    except (OSError, ValueError, KeyError) as e:  # a missing or foreign file: one line, no traceback
        sys.exit(f"error: {e}")
    print(f"{sum(r['matches'] for r in rows)} matches")
    print("| error (px) | share of matches | median score | GT of keypoint 0: positive / ignored / unmatched |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['band_px']} | {r['share']:.1f} % | {r['median_score']:.2f} | "
              f"{r['positive']:.0f} / {r['ignored']:.0f} / {r['unmatched']:.0f} % |")


if __name__ == "__main__":
    main()
