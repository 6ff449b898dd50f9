"""Homography evaluation (paper Table 1): precision / recall / F1 at 3 px and AUC of the corner error
of the homography estimated from the matches (RANSAC), for SAM and the baselines alike."""
from __future__ import annotations

import contextlib
import copy
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ..cancel import check_cancelled
from ..data.pairs import PairDataset, collate, ignore_padding, to_model_input
from ..features.base import require_descriptor_dim
from ..io import hloc
from ..robust import find_homography
from ..geometry import homography_corner_error
from .metrics import homography_match_counts, summarize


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


def check_compatible(matcher, attrs: dict, source: str) -> list[str]:
    """Errors (ValueError) for descriptors the matcher cannot take; notices for mere feature-name mismatches."""
    notices = []
    dim = attrs.get("descriptor_dim")
    require_descriptor_dim(dim, matcher.input_dim, source, f"matcher '{matcher.name}'")
    feats = attrs.get("features")
    if matcher.features and feats and str(feats) != str(matcher.features):
        notices.append(f"{source} holds {feats} features but the weights were trained on {matcher.features}")
    return notices


PREDICTIONS_FORMAT = "sam-homography-predictions"


def _prediction_attrs(matcher, dataset, mask_padding: bool) -> dict:
    """What a predictions file was made from: a stored file is reused only for the same matcher, data and padding."""
    return {"sam_predictions": PREDICTIONS_FORMAT, "sam_matcher": matcher.name,
            "sam_matcher_info": json.dumps(matcher.info, sort_keys=True, default=str),
            "sam_data": str(Path(dataset.path).resolve()), "sam_mask_padding": int(bool(mask_padding))}


def predict_homography_pairs(dataset, matcher, predictions, batch_size: int = 8, mask_padding: bool = True,
                             progress=None) -> dict:
    """Run `matcher` on the pairs of `dataset` into `predictions`, an hloc matches.h5 (one group per pair key,
    `matches0` / `matching_scores0`; sam.io.hloc), resuming a file of the same matcher, data and padding.
    Returns {"predicted": pairs run now, "reused": pairs found in the file, "match_ms_per_pair"}."""
    predictions = Path(predictions)
    attrs = _prediction_attrs(matcher, dataset, mask_padding)
    done = set()
    if predictions.exists():
        hloc.check_predictions(predictions, attrs)
        with hloc.open_h5(predictions) as f:
            done = {k for k in dataset.keys if k in f and all(d in f[k] for d in hloc.REQUIRED_MATCHES)}
    todo = [i for i, k in enumerate(dataset.keys) if k not in done]
    writer = hloc.H5Committer(predictions, attrs)
    t_match = 0.0
    try:
        for start in range(0, len(todo), batch_size):
            check_cancelled()
            rows = todo[start:start + batch_size]
            batch = collate([dataset[i] for i in rows])
            t = time.perf_counter()
            pred = matcher(to_model_input(batch, mask_padding))
            t_match += time.perf_counter() - t
            m0 = pred["matches0"].numpy()
            s0 = pred["matching_scores0"].numpy() if "matching_scores0" in pred else (m0 >= 0).astype(np.float32)
            for b, i in enumerate(rows):
                writer.add(dataset.keys[i], hloc.matches_to_datasets(m0[b], s0[b]))
            writer.maybe_commit()
            if progress:
                progress(len(rows))
    finally:
        writer.commit()
    if progress and done:
        progress(len(done))
    return {"predicted": len(todo), "reused": len(done), "match_ms_per_pair": 1000 * t_match / max(1, len(todo))}


def score_homography(dataset, predictions, threshold: float = 3.0, ransac: str = "ransac", ransac_threshold: float = 3.0,
                     auc_thresholds=AUC_THRESHOLDS, mask_padding: bool = True) -> tuple[list[dict], dict]:
    """(per-pair rows, summary) of stored predictions against the pair file's ground truth: no network runs, so
    re-scoring with other thresholds is cheap. With `mask_padding`, padding keypoints are ignored by the metrics."""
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
            w, h = (int(v) for v in item["image_size"].tolist())
            stats = evaluate_pair(item["keypoints0"].numpy(), item["keypoints1"].numpy(), m0, gt0.numpy(),
                                  item["H_0to1"].numpy().astype(np.float64), (w, h), threshold, ransac, ransac_threshold)
            stats["pair"] = key
            per_pair.append(stats)
    return per_pair, summarize(per_pair, auc_thresholds)


def evaluate_homography(data, matcher, batch_size: int = 8, max_pairs: int | None = None, threshold: float = 3.0,
                        ransac: str = "ransac", ransac_threshold: float = 3.0, auc_thresholds=AUC_THRESHOLDS,
                        mask_padding: bool = True, progress=None, predictions=None) -> dict:
    """Table 1 over an h5 pair file (or a PairDataset): precision / recall / F1 at `threshold` px and the
    AUC of the corner error of the RANSAC homography, for any matcher of `sam.eval.baselines`.

    Two steps joined by a file: `predict_homography_pairs` writes (or reuses) the matches as an hloc matches.h5
    `predictions` (default: a temporary file, removed after scoring), then `score_homography` scores it; the report
    names the file it scored. `progress(n)` is called after each batch of n pairs. With `mask_padding` (default)
    the random keypoints that only fill images up to K are hidden from every matcher and ignored by the metrics:
    real use (`samcli match`, `match-pairs`) never pads."""
    dataset = data if isinstance(data, PairDataset) else PairDataset(data, max_pairs)
    if max_pairs and len(dataset) > max_pairs:  # a view of the first pairs: the caller's dataset is left as it is
        dataset = copy.copy(dataset)
        dataset.keys = dataset.keys[:max_pairs]
    notices = check_compatible(matcher, dataset.attrs, dataset.path)
    t0 = time.perf_counter()
    kept = predictions is not None
    with contextlib.ExitStack() as stack:
        if not kept:
            predictions = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sam-eval-"))) / "matches.h5"
        run = predict_homography_pairs(dataset, matcher, predictions, batch_size, mask_padding, progress)
        per_pair, summary = score_homography(dataset, predictions, threshold, ransac, ransac_threshold, auc_thresholds,
                                             mask_padding)
    summary["match_ms_per_pair"] = run["match_ms_per_pair"]
    if run["reused"]:
        notices.append(f"scored {run['reused']} stored predictions of {predictions} (the matcher ran on {run['predicted']})")
    return {"kind": "homography", "matcher": matcher.name, "matcher_info": matcher.info, "data": str(dataset.path),
            "data_features": str(dataset.attrs.get("features", "")), "notices": notices,
            "predictions": str(predictions) if kept else None,
            "predictions_reused": run["reused"],
            "settings": {"threshold_px": threshold, "ransac": ransac, "ransac_threshold_px": ransac_threshold,
                         "auc_thresholds_px": list(auc_thresholds), "batch_size": batch_size,
                         "mask_padding": mask_padding},
            "summary": summary, "time_s": time.perf_counter() - t0, "per_pair": per_pair}


def table1_row(summary: dict) -> dict:
    """The Table 1 columns of a summary (missing AUCs -> None)."""
    return {k: summary.get(k) for k in TABLE1_COLUMNS}
