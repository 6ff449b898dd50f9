"""The prediction step of every evaluation on a pair file (homography or depth pairs): a matcher's matches on
the file's stored features, written to an hloc matches.h5 that the scorers read (sam.eval.homography,
sam.eval.depth_pairs). A stored file is resumed or reused only for the same matcher, data and padding."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..cancel import check_cancelled
from ..data.pairs import collate, to_model_input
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


PREDICTIONS_FORMAT = "sam-homography-predictions"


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
