"""Evaluation on a depth pair file (`samcli prepare depth-pairs`): the matches of a matcher on the file's stored
features, scored against its depth ground truth (precision / recall / F1 of the GT matches) and its relative
pose (essential-matrix AUC at 5/10/20 degrees, as `samcli eval pose`).

The same keypoints for every matcher and no feature extraction: a held-out set of rendered scenes scores in
seconds, which makes it the pose validation of training levers. Two steps joined by a file, as in
sam.eval.homography: `sam.eval.predict.predict_pair_file` writes the matches, `score_depth_pairs` reads them.
"""
from __future__ import annotations

from ..data.pairs import PairDataset
from .metrics import gt_match_counts, summarize
from .pose import evaluate_pose_pair, summarize_pose
from .predict import predict_and_score, stored_matches


def score_depth_pairs(dataset: PairDataset, predictions, threshold_px: float = 1.0, confidence: float = 0.99999,
                      method: str = "ransac", mask_padding: bool = True) -> tuple[list[dict], dict]:
    """(per-pair rows, summary) of stored predictions: the pose summary of `summarize_pose` plus precision /
    recall / F1 (percent) of the depth GT matches (ignored keypoints, and padding with `mask_padding`, not counted)."""
    if "T_0to1" not in (dataset[0] if len(dataset) else {}):
        raise ValueError(f"{dataset.path} holds no depth ground truth (T_0to1): write it with samcli prepare depth-pairs")
    per_pair = []
    for key, item, m0, gt0 in stored_matches(dataset, predictions, mask_padding):
        row = evaluate_pose_pair(item["keypoints0"].numpy(), item["keypoints1"].numpy(), m0, item["K0"].numpy(),
                                 item["K1"].numpy(), item["T_0to1"].numpy(), threshold_px, confidence, method)
        row.update(gt_match_counts(m0, gt0), pair=key)
        per_pair.append(row)
    summary = summarize_pose(per_pair)
    matches = summarize(per_pair)
    summary.update(gt_precision=matches["precision"], gt_recall=matches["recall"], gt_f1=matches["f1"])
    return per_pair, summary


def evaluate_depth_pairs(data, matcher, batch_size: int = 8, threshold_px: float = 1.0, confidence: float = 0.99999,
                         method: str = "ransac", mask_padding: bool = True, progress=None, predictions=None) -> dict:
    """The report of `matcher` on the depth pair file `data` (path or PairDataset); `predictions` keeps the
    matches file (reused when it holds this matcher's matches on this data), default a temporary one."""
    dataset = data if isinstance(data, PairDataset) else PairDataset(data)
    report = predict_and_score(dataset, matcher,
                               lambda p: score_depth_pairs(dataset, p, threshold_px, confidence, method, mask_padding),
                               predictions, batch_size, mask_padding, progress)
    settings = {"ransac": method, "ransac_threshold_px": threshold_px, "confidence": confidence,
                "batch_size": batch_size, "mask_padding": mask_padding}
    return {"kind": "depth-pairs", **report, "settings": settings}
