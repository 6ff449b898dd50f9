"""The prediction step of every evaluation on a pair file (homography or depth pairs): a matcher's matches on
the file's stored features, written to an hloc matches.h5 that the scorers read (sam.eval.homography,
sam.eval.depth_pairs). A stored file is resumed or reused only for the same matcher, data and padding."""
from __future__ import annotations

import contextlib
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ..cancel import check_cancelled
from ..data.pairs import collate, ignore_padding, to_model_input
from ..features.base import require_descriptor_dim
from ..io import hloc


def check_compatible(matcher, attrs: dict, source: str) -> list[str]:
    """Errors (ValueError) for descriptors the matcher cannot take; notices for mere feature-name mismatches."""
    notices = []
    dim = attrs.get("descriptor_dim")
    require_descriptor_dim(dim, matcher.input_dim, source, f"matcher '{matcher.name}'")
    feats = attrs.get("features")
    if matcher.features and feats and str(feats) != str(matcher.features):
        notices.append(f"{source} holds {feats} features but the weights were trained on {matcher.features}")
    return notices


PREDICTIONS_FORMAT = "sam-homography-predictions"  # for depth pairs too: the name files written earlier carry


def _prediction_attrs(matcher, dataset, mask_padding: bool) -> dict:
    """What a predictions file was made from: a stored file is reused only for the same matcher, data and padding."""
    return {"sam_predictions": PREDICTIONS_FORMAT, "sam_matcher": matcher.name,
            "sam_matcher_info": json.dumps(matcher.info, sort_keys=True, default=str),
            "sam_data": str(Path(dataset.path).resolve()), "sam_mask_padding": int(bool(mask_padding))}


def predict_pair_file(dataset, matcher, predictions, batch_size: int = 8, mask_padding: bool = True,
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


def stored_matches(dataset, predictions, mask_padding: bool = True):
    """(key, item, matches0 [M], gt_matches0 [M]) of every pair of `dataset` from the matches.h5 `predictions`,
    for the scorers; with `mask_padding` the padding keypoints' ground truth is ignored (-2)."""
    with hloc.open_h5(predictions) as f:
        for i, key in enumerate(dataset.keys):
            check_cancelled()
            if key not in f:
                raise ValueError(f"{predictions} has no prediction for pair {key} of {dataset.path}")
            item = dataset[i]
            gt0 = item["gt_matches0"]
            if mask_padding:
                gt0 = ignore_padding(gt0[None], item["scores0"][None], item["scores1"][None])[0]
            yield key, item, hloc.read_match_group(f, key)[0], gt0.numpy()


def predict_and_score(dataset, matcher, score, predictions=None, batch_size: int = 8, mask_padding: bool = True,
                      progress=None) -> dict:
    """`predict_pair_file` into `predictions` (default: a temporary file, removed after), then `score(predictions)`
    -> (per_pair, summary). Returns the parts of a report both pair-file evaluations share."""
    notices = check_compatible(matcher, dataset.attrs, dataset.path)
    t0 = time.perf_counter()
    kept = predictions is not None
    with contextlib.ExitStack() as stack:
        if not kept:
            predictions = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sam-eval-"))) / "matches.h5"
        run = predict_pair_file(dataset, matcher, predictions, batch_size, mask_padding, progress)
        per_pair, summary = score(predictions)
    summary["match_ms_per_pair"] = run["match_ms_per_pair"]
    if run["reused"]:
        notices.append(f"scored {run['reused']} stored predictions of {predictions} (the matcher ran on {run['predicted']})")
    return {"matcher": matcher.name, "matcher_info": matcher.info, "data": str(dataset.path),
            "data_features": str(dataset.attrs.get("features", "")), "notices": notices,
            "predictions": str(predictions) if kept else None, "predictions_reused": run["reused"],
            "summary": summary, "time_s": time.perf_counter() - t0, "per_pair": per_pair}
