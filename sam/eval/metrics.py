"""Metric functions shared by every evaluation (SAM and baselines alike)."""
from __future__ import annotations

import numpy as np

from ..geometry import warp_points


def symmetric_match_errors(kpts0, kpts1, matches0, H_0to1) -> np.ndarray:
    """For each predicted match i -> matches0[i] >= 0 (in order of i): max(|H p0 - p1|, |p0 - H^-1 p1|) in pixels.
    -> [n_pred]."""
    matches0 = np.asarray(matches0)
    idx0 = np.nonzero(matches0 >= 0)[0]
    if len(idx0) == 0:
        return np.zeros(0)
    p0, p1 = np.asarray(kpts0)[idx0], np.asarray(kpts1)[matches0[idx0]]
    e01 = np.linalg.norm(warp_points(p0, H_0to1) - p1, axis=1)
    e10 = np.linalg.norm(p0 - warp_points(p1, np.linalg.inv(H_0to1)), axis=1)
    return np.maximum(e01, e10)


def homography_match_correctness(kpts0, kpts1, matches0, H_0to1, threshold=3.0) -> np.ndarray:
    """For each predicted match i -> matches0[i] >= 0: symmetric reprojection error < threshold. -> bool [n_pred]."""
    return symmetric_match_errors(kpts0, kpts1, matches0, H_0to1) < threshold


def precision_recall(n_correct: int, n_pred: int, n_gt: int) -> tuple[float, float]:
    """Precision = correct / predicted, recall = correct / GT matches. With nothing predicted, precision
    is 1 if there was nothing to find and 0 otherwise; with no GT match, recall is 1."""
    precision = n_correct / n_pred if n_pred else (1.0 if n_gt == 0 else 0.0)
    recall = min(n_correct / n_gt, 1.0) if n_gt else 1.0
    return precision, recall


def f1_score(precision: float, recall: float) -> float:
    return 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0


def pose_auc(errors, thresholds) -> list[float]:
    """Exact AUC of the recall-vs-error curve up to each threshold (SuperGlue's trapezoid)."""
    errors = np.sort(np.asarray(errors, dtype=np.float64))
    n = len(errors)
    if n == 0:
        return [0.0 for _ in thresholds]
    recall = (np.arange(n) + 1) / n
    errors = np.concatenate([[0.0], errors])
    recall = np.concatenate([[0.0], recall])
    aucs = []
    for t in thresholds:
        last = np.searchsorted(errors, t)
        r = np.concatenate([recall[:last], [recall[last - 1]]])
        e = np.concatenate([errors[:last], [t]])
        aucs.append(float(np.trapezoid(r, x=e) / t))
    return aucs


def approximate_auc(errors, thresholds, step: float = 5.0) -> list[float]:
    """Mean accuracy over bins of `step` up to each threshold (the 'approximate AUC' of SuperGlue's paper)."""
    errors = np.asarray(errors, dtype=np.float64)
    out = []
    for t in thresholds:
        bins = np.arange(step, t + 1e-9, step)
        out.append(float(np.mean([(errors < b).mean() for b in bins])) if len(errors) else 0.0)
    return out


def homography_match_counts(kpts0, kpts1, matches0, gt_matches0, H_0to1, threshold=3.0) -> dict:
    """Counts of one pair for Table 1, with ignored keypoints (gt_matches0 == -2) left out.

    n_pred: predicted matches i -> matches0[i] >= 0 whose keypoint i is not ignored;
    n_correct: those with symmetric reprojection error < threshold;
    n_gt: GT matches (gt_matches0 >= 0); n_found: GT matches whose prediction is correct.
    precision = n_correct / n_pred, recall = n_found / n_gt (so recall never exceeds 1)."""
    matches0, gt = np.asarray(matches0), np.asarray(gt_matches0)
    correct = np.zeros(len(matches0), bool)
    correct[matches0 >= 0] = homography_match_correctness(kpts0, kpts1, matches0, H_0to1, threshold)
    counted = (matches0 >= 0) & (gt != -2)
    return {"n_pred": int(counted.sum()), "n_correct": int((correct & counted).sum()),
            "n_gt": int((gt >= 0).sum()), "n_found": int((correct & (gt >= 0)).sum())}


def reprojection_errors(kpts0, kpts1, matches0, H_0to1) -> np.ndarray:
    """One-way error |H p0 - p1| of each predicted match (D2-Net's HPatches protocol). -> [n_pred]."""
    matches0 = np.asarray(matches0)
    idx0 = np.nonzero(matches0 >= 0)[0]
    if len(idx0) == 0:
        return np.zeros(0)
    p0, p1 = np.asarray(kpts0)[idx0], np.asarray(kpts1)[matches0[idx0]]
    return np.linalg.norm(warp_points(p0, H_0to1) - p1, axis=1)


def mean_matching_accuracy(errors_per_pair, thresholds) -> list[float]:
    """MMA: mean over pairs of the fraction of a pair's matches with error <= t (a pair without
    matches scores 0), for each threshold t."""
    if len(errors_per_pair) == 0:
        return [0.0 for _ in thresholds]
    out = []
    for t in thresholds:
        acc = [float((np.asarray(e) <= t).mean()) if len(e) else 0.0 for e in errors_per_pair]
        out.append(float(np.mean(acc)))
    return out


# ---------------------------------------------------------------- per-pair counts and their summary
def pair_match_counts(kpts0, kpts1, matches0, gt_matches0, H_0to1, threshold=3.0) -> dict:
    """Counts of one pair: predicted, correct (symmetric reprojection < threshold), GT matches."""
    correct = homography_match_correctness(kpts0, kpts1, matches0, H_0to1, threshold)
    return {"n_pred": int((np.asarray(matches0) >= 0).sum()), "n_correct": int(correct.sum()),
            "n_gt": int((np.asarray(gt_matches0) >= 0).sum())}


def gt_match_counts(matches0, gt_matches0) -> dict:
    """Counts of one pair against depth ground truth (for validation without a homography), in the format of
    summarize: n_pred = predicted matches of keypoints that are not ignored (gt != -2),
    n_correct = those equal to the GT match, n_gt = GT matches."""
    m, gt = np.asarray(matches0), np.asarray(gt_matches0)
    counted = (m >= 0) & (gt != -2)
    return {"n_pred": int(counted.sum()), "n_correct": int((counted & (m == gt)).sum()), "n_gt": int((gt >= 0).sum())}


def pair_precision_recall(p: dict) -> tuple[float, float]:
    """Precision and recall of one pair's counts. Pairs counted by `homography_match_counts` (with "n_found") take
    recall = n_found / n_gt."""
    precision, recall = precision_recall(p["n_correct"], p["n_pred"], p["n_gt"])
    if "n_found" in p:
        recall = p["n_found"] / p["n_gt"] if p["n_gt"] else 1.0
    return precision, recall


def summarize(per_pair: list[dict], auc_thresholds=(1, 3, 5, 10)) -> dict:
    """Mean precision and recall over pairs (`pair_precision_recall`), F1 of those means, corner-error AUCs
    (percent)."""
    pr = [pair_precision_recall(p) for p in per_pair]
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


# ---------------------------------------------------------------- match thresholds
def matches_above(matches0, scores0, min_score: float | None) -> np.ndarray:
    """matches0 [M] with the matches whose score is not above `min_score` unmatched (-1); None keeps them all."""
    matches0 = np.asarray(matches0)
    if min_score is None:
        return matches0
    return np.where(np.asarray(scores0) > min_score, matches0, -1)


def check_sweep_thetas(info: dict, thetas, option: str = "--threshold") -> float:
    """The threshold the matcher of `info` (a report's matcher_info with its "name") ran at, checked to be at most
    every θ of `thetas`; `option` is the command's option that sets it, for the error.
    SAM and LightGlue keep a mutual match when its score exceeds their threshold, and the score does not depend on
    it, so the matches stored at θ0 re-thresholded at θ ≥ θ0 are exactly those of a run at θ."""
    run = info.get("match_threshold", info.get("filter_threshold"))
    if run is None:
        raise ValueError(f"--thetas needs SAM or LightGlue, whose matches carry their scores, not '{info['name']}'")
    low = [t for t in thetas if not 0.0 <= t <= 1.0 or t < run]
    if low:
        raise ValueError(f"--thetas must lie between the run's threshold ({run:g}) and 1, not {low[0]:g}: a lower one "
                         f"needs a run at it ({option})")
    return float(run)


def matcher_info_at(info: dict, theta: float) -> dict:
    """A report's matcher_info with its threshold (SAM's match_threshold, LightGlue's filter_threshold) set to θ:
    what a run at θ records, for the reports of a θ sweep."""
    return {**info, "match_threshold" if "match_threshold" in info else "filter_threshold": theta}
