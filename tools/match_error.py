"""How precisely a matcher's correct matches are placed on homography pairs: the reprojection error of the matches
the evaluation counts as correct, from a pair file and an `samcli eval homography` matches.h5 (README, SAM-RootSIFT):

    python tools/match_error.py data/rootsift/hard.h5 runs/sift_cand/hard_nn-ratio.matches.h5 runs/sift_cand/hard_r3.matches.h5
"""
from __future__ import annotations

import argparse

import h5py
import numpy as np

from sam.eval.metrics import homography_match_correctness, reprojection_errors


def correct_match_errors(pairs: h5py.Group, matches: h5py.File, threshold: float) -> np.ndarray:
    """One-way reprojection errors (px, image 1) of every correct match of every pair, "correct" as the evaluation
    counts it (symmetric error below `threshold`, sam.eval.metrics)."""
    out = []
    for name, g in pairs.items():
        k0, k1, m0, H = g["keypoints0"][()], g["keypoints1"][()], matches[name]["matches0"][()], g["H_0to1"][()]
        err = reprojection_errors(k0, k1, m0, H)
        out.append(err[homography_match_correctness(k0, k1, m0, H, threshold)])
    return np.concatenate(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", help="homography pair file (samcli prepare homography)")
    ap.add_argument("matches", nargs="+", help="matches.h5 of samcli eval homography on those pairs")
    ap.add_argument("--threshold", type=float, default=3.0)
    a = ap.parse_args()
    with h5py.File(a.pairs, "r") as f:
        for path in a.matches:
            with h5py.File(path, "r") as m:
                e = correct_match_errors(f["pairs"], m, a.threshold)
            print(f"{path}: {len(e)} correct matches, error mean {e.mean():.2f} px, median {np.median(e):.2f}, "
                  f"under 1 px {100 * (e < 1).mean():.0f} %")


if __name__ == "__main__":
    main()
