"""Evaluation on a depth pair file (`samcli prepare depth-pairs`): the matches of a matcher on the file's stored
features, scored against its depth ground truth (precision / recall / F1 of the GT matches) and its relative
pose (essential-matrix AUC at 5/10/20 degrees, as `samcli eval pose`).

The same keypoints for every matcher and no feature extraction: a held-out set of rendered scenes scores in
seconds, which makes it the pose validation of training levers. Two steps joined by a file, as in
sam.eval.homography: `sam.eval.predict.predict_pair_file` writes the matches, `score_depth_pairs` reads them.
"""
from __future__ import annotations

import contextlib
import tempfile
import time
from pathlib import Path

from ..cancel import check_cancelled
from ..data.pairs import PairDataset, ignore_padding
from ..io import hloc
from .metrics import gt_match_counts, summarize
from .pose import evaluate_pose_pair, summarize_pose
from .predict import check_compatible, predict_pair_file


def score_depth_pairs(dataset: PairDataset, predictions, threshold_px: float = 1.0, confidence: float = 0.99999,
                      method: str = "ransac", mask_padding: bool = True) -> tuple[list[dict], dict]:
    """(per-pair rows, summary) of stored predictions: the pose summary of `summarize_pose` plus precision /
    recall / F1 (percent) of the depth GT matches (ignored keypoints, and padding with `mask_padding`, not counted)."""
    if "T_0to1" not in (dataset[0] if len(dataset) else {}):
        raise ValueError(f"{dataset.path} holds no depth ground truth (T_0to1): write it with samcli prepare depth-pairs")
    per_pair = []
    with hloc.open_h5(predictions) as f:
        for i, key in enumerate(dataset.keys):
            check_cancelled()
            if key not in f:
                raise ValueError(f"{predictions} has no prediction for pair {key} of {dataset.path}")
            item = dataset[i]
            m0 = hloc.read_match_group(f, key)[0]
            gt0 = item["gt_matches0"]
            if mask_padding:
                gt0 = ignore_padding(gt0[None], item["scores0"][None], item["scores1"][None])[0]
            row = evaluate_pose_pair(item["keypoints0"].numpy(), item["keypoints1"].numpy(), m0, item["K0"].numpy(),
                                     item["K1"].numpy(), item["T_0to1"].numpy(), threshold_px, confidence, method)
            row.update(gt_match_counts(m0, gt0.numpy()), pair=key)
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
    notices = check_compatible(matcher, dataset.attrs, dataset.path)
    t0 = time.perf_counter()
    kept = predictions is not None
    with contextlib.ExitStack() as stack:
        if not kept:
            predictions = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sam-eval-"))) / "matches.h5"
        run = predict_pair_file(dataset, matcher, predictions, batch_size, mask_padding, progress)
        per_pair, summary = score_depth_pairs(dataset, predictions, threshold_px, confidence, method, mask_padding)
    summary["match_ms_per_pair"] = run["match_ms_per_pair"]
    if run["reused"]:
        notices.append(f"scored {run['reused']} stored predictions of {predictions} (the matcher ran on {run['predicted']})")
    return {"kind": "depth-pairs", "matcher": matcher.name, "matcher_info": matcher.info, "data": str(dataset.path),
            "data_features": str(dataset.attrs.get("features", "")), "notices": notices,
            "predictions": str(predictions) if kept else None, "predictions_reused": run["reused"],
            "settings": {"ransac": method, "ransac_threshold_px": threshold_px, "confidence": confidence,
                         "batch_size": batch_size, "mask_padding": mask_padding},
            "summary": summary, "time_s": time.perf_counter() - t0, "per_pair": per_pair}
