"""Homography evaluation (paper Table 1): precision / recall / F1 at 3 px and AUC of the corner error
of the homography estimated from the matches (RANSAC), for SAM and the baselines alike."""
from __future__ import annotations

import cv2
import numpy as np

from ..geometry import homography_corner_error
from .metrics import f1_score, homography_match_correctness, pose_auc, precision_recall


def pair_match_counts(kpts0, kpts1, matches0, gt_matches0, H_0to1, threshold=3.0) -> dict:
    """Counts of one pair: predicted, correct (symmetric reprojection < threshold), GT matches."""
    correct = homography_match_correctness(kpts0, kpts1, matches0, H_0to1, threshold)
    return {"n_pred": int((np.asarray(matches0) >= 0).sum()), "n_correct": int(correct.sum()),
            "n_gt": int((np.asarray(gt_matches0) >= 0).sum())}


def estimate_homography(kpts0, kpts1, matches0, method="ransac", threshold=3.0):
    """H_0to1 from the matches (cv2.findHomography; None when fewer than 4 matches or failure)."""
    matches0 = np.asarray(matches0)
    idx0 = np.nonzero(matches0 >= 0)[0]
    if len(idx0) < 4:
        return None, np.zeros(0, bool)
    p0 = np.asarray(kpts0, np.float64)[idx0]
    p1 = np.asarray(kpts1, np.float64)[matches0[idx0]]
    flag = {"ransac": cv2.RANSAC, "usac": cv2.USAC_MAGSAC, "lmeds": cv2.LMEDS}[method]
    H, inliers = cv2.findHomography(p0, p1, flag, threshold, maxIters=2000, confidence=0.999)
    if H is None:
        return None, np.zeros(len(idx0), bool)
    return H, inliers.ravel().astype(bool)


def summarize(per_pair: list[dict], auc_thresholds=(1, 3, 5, 10)) -> dict:
    """Mean precision and recall over pairs, F1 of those means, corner-error AUCs (percent)."""
    pr = [precision_recall(p["n_correct"], p["n_pred"], p["n_gt"]) for p in per_pair]
    precision = float(np.mean([p for p, _ in pr])) if pr else 0.0
    recall = float(np.mean([r for _, r in pr])) if pr else 0.0
    out = {"pairs": len(per_pair), "precision": 100 * precision, "recall": 100 * recall,
           "f1": 100 * f1_score(precision, recall),
           "matches_per_pair": float(np.mean([p["n_pred"] for p in per_pair])) if per_pair else 0.0}
    errors = [p["corner_error"] for p in per_pair if "corner_error" in p]
    if errors:
        for t, a in zip(auc_thresholds, pose_auc(errors, auc_thresholds)):
            out[f"auc@{t}px"] = 100 * a
    return out


def evaluate_pair(kpts0, kpts1, matches0, gt_matches0, H_0to1, image_size=(640, 480), threshold=3.0,
                  ransac: str | None = "ransac", ransac_threshold=3.0) -> dict:
    stats = pair_match_counts(kpts0, kpts1, matches0, gt_matches0, H_0to1, threshold)
    if ransac:
        H, _ = estimate_homography(kpts0, kpts1, matches0, ransac, ransac_threshold)
        stats["corner_error"] = homography_corner_error(H, H_0to1, *image_size)
    return stats
