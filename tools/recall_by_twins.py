"""Recall of SIFT's orientation twins against keypoints without one, from stored predictions (README "SAM-RootSIFT r6").

SIFT puts one keypoint per dominant orientation at one position. Per predictions file of `samcli eval homography`:
the GT matches of image 0's keypoints that share their position with another keypoint ("twin") and of the others
("single"), the share of them found (a predicted match within 3 px), and the wrong matches of each kind.

    python tools/recall_by_twins.py data/rootsift_hard/hard_val.h5 runs/sift_sel6/hard_val_r5_t0.2.matches.h5 ...
"""
from __future__ import annotations

import argparse
from pathlib import Path

import h5py
import numpy as np

from sam.eval.metrics import homography_match_correctness


def counts(pairs, predictions) -> dict:
    out = {"twin": np.zeros(3, int), "single": np.zeros(3, int)}  # GT matches, found, wrong predictions
    for key in predictions:
        g = pairs[key]
        k0, k1, gt = g["keypoints0"][()], g["keypoints1"][()], g["gt_matches0"][()]
        m = predictions[key]["matches0"][()]
        twin = (np.linalg.norm(k0[:, None] - k0[None], axis=-1) == 0).sum(1) > 1
        predicted = m >= 0
        correct = np.zeros(len(m), bool)
        correct[predicted] = homography_match_correctness(k0, k1, m, g["H_0to1"][()])
        for name, sel in (("twin", twin), ("single", ~twin)):
            out[name] += [((gt >= 0) & sel).sum(), ((gt >= 0) & sel & correct).sum(),
                          (predicted & ~correct & (gt != -2) & sel).sum()]
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pairs", help="the pair file the predictions were made on")
    parser.add_argument("predictions", nargs="+", help="*.matches.h5 of samcli eval homography")
    args = parser.parse_args()
    missing = [p for p in [args.pairs, *args.predictions] if not Path(p).is_file()]
    if missing:
        raise SystemExit(f"error: no such file: {missing[0]}")
    print("| predictions | twins: GT matches, recall %, wrong | single: GT matches, recall %, wrong |")
    print("|---|---|---|")
    with h5py.File(args.pairs, "r") as f:
        for path in args.predictions:
            with h5py.File(path, "r") as p:
                c = counts(f["pairs"], p)
            cells = [f"{n}, {100 * found / max(n, 1):.1f}, {wrong}" for n, found, wrong in (c["twin"], c["single"])]
            print(f"| {path} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
