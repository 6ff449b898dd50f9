"""A θ rule with a floor on the match count, emulated on stored predictions (their match scores kept).

Keeps the stored mutual matches scored above --theta; a pair left with fewer than --min-matches keeps instead its
--min-matches best-scored ones above --floor (at least the stored run's own θ: lower ones were not stored). Scored
as the eval commands score (the same estimators, RANSAC draws and metrics); --min-matches 0 reproduces their θ sweep.
Used in docs/evaluation.md ("Rendered rooms").

    python tools/min_matches.py pose runs/room/cam_r12_t0.05.h5 --theta 0.15 --min-matches 100 --floor 0.05
    python tools/min_matches.py image-pairs runs/room/cap/hard_aliked_t0.05.matches.h5 --data data/capture_val/hard \
        --features-h5 runs/room/cap/hard_aliked.features.h5 --theta 0.15 --min-matches 100 --floor 0.05
"""
import argparse

import numpy as np


def keep_at_least(matches0: np.ndarray, scores0: np.ndarray, theta: float, min_matches: int, floor: float) -> np.ndarray:
    """matches0 above theta, or, when fewer than min_matches, the min_matches best above floor (-1 elsewhere)."""
    valid = matches0 >= 0
    keep = valid & (scores0 > theta)
    if keep.sum() < min_matches:
        candidates = np.nonzero(valid & (scores0 > floor))[0]
        keep = np.zeros_like(keep)
        keep[candidates[np.argsort(-scores0[candidates], kind="stable")][:min_matches]] = True
    return np.where(keep, matches0, -1)


def pose(args, select) -> dict:
    from sam.eval.pose import score_pose, summarize_pose

    s = summarize_pose(score_pose(args.predictions, seeds=args.ransac_seeds, select=select)[0])
    return {"AUC@5/10/20": " / ".join(f"{v:.1f}" for v in s["auc"].values()),
            "matches per pair": f"{s['matches_per_pair']:.1f}", "pairs without an estimate": s["failed_estimates"]}


def image_pairs(args, select) -> dict:
    from sam.eval.image_pairs import read_image_pair_set, reverse_pair_set, score_image_pairs

    pair_set = read_image_pair_set(args.data)
    if args.reversed:
        pair_set = reverse_pair_set(pair_set)
    s = score_image_pairs(pair_set, args.features_h5, args.predictions, select=select)[1]
    return {"F1": f"{s['f1']:.1f}", "precision": f"{s['precision']:.1f}", "recall": f"{s['recall']:.1f}",
            "AUC@10 px": f"{s['auc@10px']:.1f}", "matches per pair": f"{s['matches_per_pair']:.1f}"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["pose", "image-pairs"])
    ap.add_argument("predictions", help="eval pose --predictions h5, or eval image-pairs' matches h5")
    ap.add_argument("--theta", type=float, required=True)
    ap.add_argument("--min-matches", type=int, default=0)
    ap.add_argument("--floor", type=float, required=True)
    ap.add_argument("--ransac-seeds", type=int, default=20, help="pose")
    ap.add_argument("--data", help="image-pairs: the capture-pairs set")
    ap.add_argument("--features-h5", help="image-pairs: its features file")
    ap.add_argument("--reversed", action="store_true", help="image-pairs: a matches file of the exchanged order")
    args = ap.parse_args()

    def select(matches0, scores0):
        return keep_at_least(matches0, scores0, args.theta, args.min_matches, args.floor)

    out = (pose if args.mode == "pose" else image_pairs)(args, select)
    print(f"θ {args.theta:g}, at least {args.min_matches} above {args.floor:g}: "
          + " · ".join(f"{k} {v}" for k, v in out.items()))


if __name__ == "__main__":
    main()
