"""Homography evaluation (paper Table 1): precision / recall / F1 at 3 px and AUC of the corner error
of the homography estimated from the matches (RANSAC), for SAM and the baselines alike."""
from __future__ import annotations

import copy

import numpy as np

from ..data.pairs import PairDataset
from ..robust import find_homography
from ..geometry import homography_corner_error
from .metrics import homography_match_counts, summarize
from .predict import predict_and_score, stored_matches


def estimate_homography(kpts0, kpts1, matches0, method="ransac", threshold=3.0):
    """(H_0to1, inliers) from the matches, by the evaluation protocol's `method` (sam.robust preset: ransac | usac |
    lmeds); None when fewer than 4 matches or failure."""
    matches0 = np.asarray(matches0)
    idx0 = np.nonzero(matches0 >= 0)[0]
    if len(idx0) < 4:
        return None, np.zeros(0, bool)
    return find_homography(np.asarray(kpts0)[idx0], np.asarray(kpts1)[matches0[idx0]], threshold, method)


def evaluate_pair(kpts0, kpts1, matches0, gt_matches0, H_0to1, image_size=(640, 480), threshold=3.0,
                  ransac: str | None = "ransac", ransac_threshold=3.0) -> dict:
    """Table 1 statistics of one pair: `homography_match_counts` (ignored keypoints left out) and the
    corner error of the RANSAC homography (inf when none could be estimated)."""
    stats = homography_match_counts(kpts0, kpts1, matches0, gt_matches0, H_0to1, threshold)
    if ransac:
        H, _ = estimate_homography(kpts0, kpts1, matches0, ransac, ransac_threshold)
        stats["corner_error"] = homography_corner_error(H, H_0to1, *image_size)
    return stats


AUC_THRESHOLDS = (1, 3, 5, 10)
TABLE1_COLUMNS = ("auc@1px", "auc@3px", "auc@5px", "auc@10px", "precision", "recall", "f1", "matches_per_pair")


def score_homography(dataset, predictions, threshold: float = 3.0, ransac: str = "ransac", ransac_threshold: float = 3.0,
                     auc_thresholds=AUC_THRESHOLDS, mask_padding: bool = True) -> tuple[list[dict], dict]:
    """(per-pair rows, summary) of stored predictions against the pair file's ground truth: no network runs, so
    re-scoring with other thresholds is cheap. With `mask_padding`, padding keypoints are ignored by the metrics."""
    per_pair = []
    for key, item, m0, gt0 in stored_matches(dataset, predictions, mask_padding):
        w, h = (int(v) for v in item["image_size"].tolist())
        stats = evaluate_pair(item["keypoints0"].numpy(), item["keypoints1"].numpy(), m0, gt0,
                              item["H_0to1"].numpy().astype(np.float64), (w, h), threshold, ransac, ransac_threshold)
        stats["pair"] = key
        per_pair.append(stats)
    return per_pair, summarize(per_pair, auc_thresholds)


def evaluate_homography(data, matcher, batch_size: int = 8, max_pairs: int | None = None, threshold: float = 3.0,
                        ransac: str = "ransac", ransac_threshold: float = 3.0, auc_thresholds=AUC_THRESHOLDS,
                        mask_padding: bool = True, progress=None, predictions=None) -> dict:
    """Table 1 over an h5 pair file (or a PairDataset): precision / recall / F1 at `threshold` px and the
    AUC of the corner error of the RANSAC homography, for any matcher of `sam.eval.baselines`.

    Two steps joined by a file: `sam.eval.predict.predict_pair_file` writes (or reuses) the matches as an hloc matches.h5
    `predictions` (default: a temporary file, removed after scoring), then `score_homography` scores it; the report
    names the file it scored. `progress(n)` is called after each batch of n pairs. With `mask_padding` (default)
    the random keypoints that only fill images up to K are hidden from every matcher and ignored by the metrics:
    real use (`samcli match`, `match-pairs`) never pads."""
    dataset = data if isinstance(data, PairDataset) else PairDataset(data, max_pairs)
    if max_pairs and len(dataset) > max_pairs:  # a view of the first pairs: the caller's dataset is left as it is
        dataset = copy.copy(dataset)
        dataset.keys = dataset.keys[:max_pairs]
    report = predict_and_score(dataset, matcher, lambda p: score_homography(dataset, p, threshold, ransac, ransac_threshold,
                                                                           auc_thresholds, mask_padding),
                               predictions, batch_size, mask_padding, progress)
    settings = {"threshold_px": threshold, "ransac": ransac, "ransac_threshold_px": ransac_threshold,
                "auc_thresholds_px": list(auc_thresholds), "batch_size": batch_size, "mask_padding": mask_padding}
    return {"kind": "homography", **report, "settings": settings}


def table1_row(summary: dict) -> dict:
    """The Table 1 columns of a summary (missing AUCs -> None)."""
    return {k: summary.get(k) for k in TABLE1_COLUMNS}
