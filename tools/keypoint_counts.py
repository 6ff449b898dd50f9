"""How many real keypoints and ground-truth matches the pairs of pair files have, and where a report's F1 goes.

Pair files pad every image to K keypoints with random points of score 0 (`Extractor.pad`), which the model masks
and the metrics ignore (`sam.data.pairs.ignore_padding`); so the real count is what a matcher sees. Per file: the
mean and 10th percentile of real keypoints per image, the mean GT matches of real keypoints per pair and the share of
pairs with fewer than 10. With `--report` (a `samcli eval homography` report of one of the files), its mean
precision / recall by the pairs' GT count, the bins that `summarize` averages over with equal weight per pair.

    python tools/keypoint_counts.py data/so/train.h5 data/so/hard_val.h5 data/so/hard_val2.h5
    python tools/keypoint_counts.py --report runs/sift_sel10/hard_val_r7_t0.2.json --report runs/sift_sel10/hard_val_nn-ratio.json
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from sam.data.pairs import ignore_padding, open_pairs
from sam.eval.metrics import pair_precision_recall

GT_BINS = (0, 1, 5, 10, 20, 40, 80, 10**9)


def file_counts(path, max_pairs: int | None = None) -> dict:
    """Real keypoints per image (score > 0) and GT matches per pair of one pair file, those the metrics count
    (`ignore_padding`: neither end a padding point)."""
    kpts, gt = [], []
    with open_pairs(path) as f:
        keys = sorted(f["pairs"])[:max_pairs]
        for key in keys:
            g = f["pairs"][key]
            s0, s1 = (torch.from_numpy(g[f"scores{i}"][()]) for i in (0, 1))
            kpts += [int((s0 > 0).sum()), int((s1 > 0).sum())]
            gt0 = ignore_padding(torch.from_numpy(g["gt_matches0"][()])[None], s0[None], s1[None])
            gt.append(int((gt0 >= 0).sum()))
    kpts, gt = np.array(kpts), np.array(gt)
    return {"pairs": len(gt), "keypoints_mean": float(kpts.mean()), "keypoints_p10": float(np.percentile(kpts, 10)),
            "gt_mean": float(gt.mean()), "pairs_below_10_gt": float((gt < 10).mean())}


def report_bins(report: dict) -> list[dict]:
    """Mean precision / recall of a report's pairs binned by GT count (GT_BINS)."""
    rows = []
    per_pair = report["per_pair"]
    for lo, hi in zip(GT_BINS[:-1], GT_BINS[1:]):
        sel = [p for p in per_pair if lo <= p["n_gt"] < hi]
        if sel:
            pr = np.array([pair_precision_recall(p) for p in sel])
            rows.append({"gt": f"[{lo}, {hi})" if hi < GT_BINS[-1] else f">= {lo}", "pairs": len(sel),
                         "matches": float(np.mean([p["n_pred"] for p in sel])),
                         "precision": 100 * float(pr[:, 0].mean()), "recall": 100 * float(pr[:, 1].mean())})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="pair files (h5)")
    ap.add_argument("--report", action="append", default=[], help="a samcli eval homography report (json)")
    ap.add_argument("--max-pairs", type=int, default=None)
    args = ap.parse_args(argv)
    try:
        for path in args.files:
            c = file_counts(path, args.max_pairs)
            print(f"{path}: {c['pairs']} pairs, real keypoints per image {c['keypoints_mean']:.0f} (p10 "
                  f"{c['keypoints_p10']:.0f}), GT matches per pair {c['gt_mean']:.1f}, "
                  f"{100 * c['pairs_below_10_gt']:.0f} % of pairs < 10")
        for path in args.report:
            with open(path) as f:
                rows = report_bins(json.load(f))
            print(path)
            for r in rows:
                print(f"  GT {r['gt']:>10s}: {r['pairs']:4d} pairs, {r['matches']:6.1f} matches, "
                      f"P {r['precision']:5.1f} R {r['recall']:5.1f}")
    except (OSError, ValueError, KeyError, TypeError) as e:  # missing file, not h5 / JSON, not a pair file or report
        print(f"error: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
