"""Pose of a θ rule with a floor on the match count, emulated on stored `samcli eval pose` predictions.

Keeps the stored mutual matches scored above --theta; a pair left with fewer than --min-matches keeps instead its
--min-matches best-scored ones above --floor (at least the run's own θ, since lower ones were not stored). Scored as
`eval pose` scores (the same estimator and RANSAC draws), printing AUC@5/10/20, matches per pair and the pairs
with no estimate. Used in docs/evaluation.md ("Rendered rooms"); --min-matches 0 reproduces the sweep at --theta.

    python tools/min_matches_pose.py runs/room/cam_r12_t0.05.h5 --theta 0.15 --min-matches 100 --floor 0.05
"""
import argparse

import h5py
import numpy as np

from sam.eval.pose import PREDICTION_KEYS, SCORES_KEY, evaluate_pose_pair, summarize_pose


def keep_at_least(matches0: np.ndarray, scores0: np.ndarray, theta: float, min_matches: int, floor: float) -> np.ndarray:
    """matches0 above theta, or, when fewer than min_matches, the min_matches best above floor (-1 elsewhere)."""
    valid = matches0 >= 0
    keep = valid & (scores0 > theta)
    if keep.sum() < min_matches:
        candidates = np.nonzero(valid & (scores0 > floor))[0]
        keep = np.zeros_like(keep)
        keep[candidates[np.argsort(-scores0[candidates], kind="stable")][:min_matches]] = True
    return np.where(keep, matches0, -1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("predictions")
    ap.add_argument("--theta", type=float, required=True)
    ap.add_argument("--min-matches", type=int, default=0)
    ap.add_argument("--floor", type=float, required=True)
    ap.add_argument("--ransac-seeds", type=int, default=20)
    args = ap.parse_args()
    per_pair = []
    with h5py.File(args.predictions, "r") as f:
        for key in sorted(f):
            g = f[key]
            d = {k: np.asarray(g[k][()]) for k in PREDICTION_KEYS}
            m = keep_at_least(d["matches0"], np.asarray(g[SCORES_KEY][()]), args.theta, args.min_matches, args.floor)
            per_pair.append(evaluate_pose_pair(d["keypoints0"], d["keypoints1"], m, d["K0"], d["K1"], d["T_0to1"],
                                               1.0, 0.99999, "ransac", args.ransac_seeds))
    s = summarize_pose(per_pair)
    print(f"θ {args.theta:g}, at least {args.min_matches} above {args.floor:g}: AUC@5/10/20 "
          f"{' / '.join(f'{v:.1f}' for v in s['auc'].values())} · {s['matches_per_pair']:.1f} matches per pair · "
          f"{s['failed_estimates']} pairs without an estimate")


if __name__ == "__main__":
    main()
