"""Evaluation on image pairs with known homographies, through the user's pipeline (`samcli eval image-pairs`).

A capture set (sam.data.capture: OUT/images, OUT/pairs.txt, OUT/homographies.h5) is matched by
sam.match_pairs.match_pairs, what `samcli match-pairs` runs, with its defaults (resize to the features' matching
size, DEFAULT_MAX_KEYPOINTS keypoints) unless told otherwise, into an hloc features.h5 / matches.h5; then the files
are scored (`score_image_pairs`), without a network:
- ground truth: hloc keypoints of image 0 reprojected by H, mutual nearest within 3 px (ignored between 3 and 5 px),
  sam.geometry.homography_ground_truth as the pair files use it (sam.data.homography);
- precision / recall of the matches (sam.eval.metrics.homography_match_counts: a match is correct when its
  symmetric reprojection error is below 3 px), F1 of mean precision and mean recall over pairs (summarize);
- the corner error of the homography OpenCV's MAGSAC++ estimates from the matches, as `samcli match` does
  (sam.robust preset "magsac++", 3 px), AUC at 1 / 3 / 5 / 10 px.
The report has the fields of an `eval homography` report (kind "homography", data, per_pair with pair / n_pred /
n_correct / n_gt / n_found / corner_error, summary), so `samcli eval compare` and `eval homography --compare` read it.

Matchers other than SAM (LightGlue, the nearest-neighbour rules) run through the same match_pairs job (`pipeline_matcher`:
as it runs them, or, for a match_pairs that runs SAM only, behind its model call). The h5 files carry their provenance (match_pairs' own:
extractor, keypoints, resize, weights hash, threshold; and this set's path and content hash): a file of the same
settings is resumed or, when complete, scored again without running anything; a file of other settings is refused.
"""
from __future__ import annotations

import hashlib
import json
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..cancel import check_cancelled
from ..data import capture
from ..data.homography import HomographyConfig
from ..geometry import homography_ground_truth
from ..io import hloc
from ..io.atomic import atomic_output
from ..pairs import write_pairs
from .homography import AUC_THRESHOLDS, evaluate_pair
from .metrics import check_sweep_thetas, matcher_info_at, matches_above, summarize

RANSAC = "magsac++"  # what `samcli match` and the app estimate with (sam.matching.estimate_geometry)
POSITIVE_PX = HomographyConfig.positive_px
NEGATIVE_PX = HomographyConfig.negative_px


@dataclass
class ImagePairSet:
    root: Path
    image_dir: Path
    pairs_path: Path
    pairs: list
    homographies: dict
    fingerprint: str
    pair_order: str = "forward"  # "reversed": each pair's images exchanged (reverse_pair_set)


def read_image_pair_set(data) -> ImagePairSet:
    """A capture set's pairs and homographies, checked (FileNotFoundError / ValueError in one line)."""
    root = Path(data)
    if not root.is_dir():
        raise FileNotFoundError(f"image-pair set not found: {root}")
    pairs_path = root / capture.PAIRS_FILE
    if not pairs_path.is_file():
        raise FileNotFoundError(f"{root} has no {capture.PAIRS_FILE}: not an image-pair set (make one with "
                                "samcli prepare capture-pairs)")
    image_dir = root / capture.IMAGES_DIR
    if not image_dir.is_dir():
        raise FileNotFoundError(f"{root} has no {capture.IMAGES_DIR}/ folder")
    pairs = hloc.read_pairs(pairs_path)
    homographies = capture.read_homographies(root / capture.HOMOGRAPHIES_FILE, pairs)
    h = hashlib.sha256(pairs_path.read_bytes())
    for pair in pairs:
        h.update(homographies[pair].tobytes())
    settings = root / capture.SETTINGS_FILE
    if settings.is_file():
        h.update(settings.read_bytes())
    return ImagePairSet(root, image_dir, pairs_path, pairs, homographies, h.hexdigest())


def reverse_pair_set(pair_set: ImagePairSet) -> ImagePairSet:
    """The set's other image order: each pair (a, b) as (b, a), its homography inverted. The images and the set's
    fingerprint are the same, so one features.h5 serves both orders; the matches of each order are their own file."""
    pairs = [(n1, n0) for n0, n1 in pair_set.pairs]
    homographies = {}
    for n0, n1 in pair_set.pairs:
        H = np.linalg.inv(pair_set.homographies[(n0, n1)])
        homographies[(n1, n0)] = H / H[2, 2]
    order = "forward" if pair_set.pair_order == "reversed" else "reversed"
    return replace(pair_set, pairs=pairs, homographies=homographies, pair_order=order)


# ---------------------------------------------------------------- the matcher, as match_pairs calls it
def describe_matcher(matcher) -> dict:
    """The report's matcher_info of a sam.matching.Matcher: name, features, weights and threshold or the peer's
    settings."""
    info = {"name": matcher.matcher_name, "features": matcher.features}
    if matcher.model is not None:
        return {**info, "weights": str(matcher.weights), "match_threshold": float(matcher.model.conf["match_threshold"])}
    return {**info, **matcher.peer.info}


def _match_pairs_runs_peers() -> bool:
    """Whether sam.match_pairs matches with a Matcher's peer itself (it has `matcher_attrs`); before, it took SAM only."""
    from .. import match_pairs

    return hasattr(match_pairs, "matcher_attrs")


class _PeerModel:
    """A matcher of sam.eval.baselines behind the model call of sam.match_pairs.match_batch."""

    def __init__(self, peer, input_dim: int, threshold: float):
        self.peer = peer
        self.conf = {"input_dim": input_dim, "match_threshold": threshold}

    def __call__(self, data: dict) -> dict:
        return self.peer(data)


class _PeerAsSAM:
    """A Matcher with a peer, as a match_pairs that runs SAM only uses a Matcher (extractor, extract, long_side,
    model, weights, device): the peer behind the model call, `weights` a JSON card of its name and settings, whose
    hash match_pairs records in matches.h5 (a stored file is reused only for the same matcher)."""

    def __init__(self, matcher, card_dir: Path):
        self.matcher, self.extractor, self.device = matcher, matcher.extractor, matcher.device
        self.matcher_name, self.features, self.peer = matcher.matcher_name, matcher.features, matcher.peer
        info = matcher.peer.info
        threshold = float(info.get("filter_threshold", info.get("ratio")) or 0.0)
        self.model = _PeerModel(matcher.peer, int(matcher.extractor.descriptor_dim), threshold)
        self.weights = Path(card_dir) / f"{matcher.matcher_name}.json"
        self.weights.write_text(json.dumps(describe_matcher(matcher), sort_keys=True, default=str))

    def long_side(self, resize=None):
        return self.matcher.long_side(resize)

    def extract(self, *args, **kwargs):
        return self.matcher.extract(*args, **kwargs)


def pipeline_matcher(matcher, card_dir: Path):
    """What to give match_pairs for a sam.matching.Matcher: itself, unless it holds a peer and this match_pairs
    runs SAM only (then _PeerAsSAM)."""
    if matcher.model is not None or _match_pairs_runs_peers():
        return matcher
    return _PeerAsSAM(matcher, card_dir)


def _prepare_outputs(pair_set: ImagePairSet, matcher, pairs_path: Path, features_path: Path, matches_path: Path,
                     resize) -> dict:
    """match_pairs' provenance attributes of both files plus this set's (and the matches' image order); existing files
    must carry every one of them (hloc.check_predictions), new ones are created empty with them, so match_pairs
    extends them."""
    from ..match_pairs import MatchPairsReport, plan_job

    plan = plan_job(pair_set.pairs, pairs_path, pair_set.image_dir, features_path, matches_path, matcher,
                    resize, MatchPairsReport())
    data_attrs = {"sam_data": str(pair_set.root.resolve()), "sam_data_sha256": pair_set.fingerprint}
    # one image order per matches file: match_pairs would read a pair stored the other way round inverted
    wanted = {features_path: {**plan.feature_attrs, **data_attrs},
              matches_path: {**plan.match_attrs, **data_attrs, "sam_matcher": matcher.matcher_name,
                             "sam_pair_order": pair_set.pair_order}}
    for path, attrs in wanted.items():
        if path.exists():
            hloc.check_predictions(path, attrs)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_output(path) as tmp, hloc.open_h5(tmp, "w") as f:
                f.attrs.update(attrs)
    return wanted[matches_path]


def predict_image_pairs(pair_set: ImagePairSet, matcher, features_path, matches_path, resize: int | None = None,
                        batch_size: int | None = None, progress=None) -> tuple[dict, dict]:
    """Run match_pairs (a sam.matching.Matcher) on the set into features_path / matches_path, resuming files of the
    same settings. Returns (match_pairs report as a dict, the matcher's description)."""
    from ..match_pairs import match_pairs

    features_path, matches_path = Path(features_path), Path(matches_path)
    if features_path.resolve() == matches_path.resolve():
        raise ValueError("the features and matches files must be different files")
    with tempfile.TemporaryDirectory(prefix="sam-matcher-card-") as card_dir:
        pm = pipeline_matcher(matcher, Path(card_dir))
        pairs_path = pair_set.pairs_path
        if pair_set.pair_order == "reversed":  # match_pairs reads its pairs from a file
            pairs_path = write_pairs(Path(card_dir) / "pairs_reversed.txt", pair_set.pairs)
        attrs = _prepare_outputs(pair_set, pm, pairs_path, features_path, matches_path, resize)
        report = match_pairs(pairs_path, pair_set.image_dir, features_path, matches_path, matcher=pm,
                             resize=resize, batch_size=batch_size, progress=progress)
    info = {**describe_matcher(matcher), "extractor": attrs["sam_extractor"], "max_keypoints": int(attrs["sam_max_keypoints"]),
            "resize": int(attrs["sam_resize"]), "weights_sha256": attrs["sam_weights_sha256"]}
    return asdict(report), info


# ---------------------------------------------------------------- scoring stored files
def score_image_pairs(pair_set: ImagePairSet, features_path, matches_path, threshold: float = 3.0,
                      ransac: str = RANSAC, ransac_threshold: float = 3.0,
                      auc_thresholds=AUC_THRESHOLDS, min_score: float | None = None,
                      select=None) -> tuple[list[dict], dict]:
    """(per-pair rows, summary) of the hloc files against the set's homographies; no extractor or matcher runs.
    `min_score`: only the stored matches scored above it count (`theta_sweep`); `select(matches0, scores0) ->
    matches0`, another rule on the stored matches in its place."""
    per_pair = []
    with hloc.open_h5(features_path) as ff, hloc.open_h5(matches_path) as fm:
        for n0, n1 in pair_set.pairs:
            check_cancelled()
            f0, f1 = hloc.read_feature_arrays(ff, n0, upright=True), hloc.read_feature_arrays(ff, n1, upright=True)
            kp0, kp1 = f0["keypoints"].astype(np.float64), f1["keypoints"].astype(np.float64)
            try:
                m0, s0 = hloc.read_matches(fm, n0, n1, len(kp0))
            except KeyError:
                raise ValueError(f"{matches_path} has no matches for pair {n0} {n1}") from None
            m0 = select(m0, s0) if select is not None else matches_above(m0, s0, min_score)
            H = pair_set.homographies[(n0, n1)]
            gt0, _ = homography_ground_truth(kp0, kp1, H, POSITIVE_PX, NEGATIVE_PX)
            stats = evaluate_pair(kp0, kp1, m0, gt0, H, f0["image_size"], threshold, ransac, ransac_threshold)
            stats.update(pair=f"{n0} {n1}", keypoints0=len(kp0), keypoints1=len(kp1))
            per_pair.append(stats)
    return per_pair, summarize(per_pair, auc_thresholds)


def theta_sweep(pair_set: ImagePairSet, features_path, matches_path, thetas, threshold: float = 3.0,
                ransac_threshold: float = 3.0, auc_thresholds=AUC_THRESHOLDS) -> list[dict]:
    """[{"theta", "per_pair", "summary"}] of the stored matches at each θ of `thetas` (each ≥ the run's:
    `check_sweep_thetas`): the rows and summary a run at each θ would give, without matching again."""
    rows = []
    for t in thetas:
        per_pair, summary = score_image_pairs(pair_set, features_path, matches_path, threshold, RANSAC,
                                              ransac_threshold, auc_thresholds, min_score=t)
        rows.append({"theta": float(t), "per_pair": per_pair, "summary": summary})
    return rows


def sweep_reports(report: dict, sweep) -> list[dict]:
    """One whole report per θ of `evaluate_image_pairs`' sweep, as a run at that θ would write it but for its
    timings, and saying where it was swept from: what `samcli eval compare` reads, without matching at each θ."""
    info = report["matcher_info"]
    run = check_sweep_thetas(info | {"name": report["matcher"]}, [row["theta"] for row in sweep])
    timing = {"time_s", "predict_s", "theta_sweep"}
    return [{**{k: v for k, v in report.items() if k not in timing}, "matcher_info": matcher_info_at(info, row["theta"]),
             "swept_from_threshold": run, "summary": row["summary"], "per_pair": row["per_pair"]} for row in sweep]


def evaluate_image_pairs(data, matcher, features_path, matches_path, resize: int | None = None,
                         batch_size: int | None = None, threshold: float = 3.0, ransac_threshold: float = 3.0,
                         auc_thresholds=AUC_THRESHOLDS, progress=None, thetas=(),
                         reversed_order: bool = False) -> tuple[dict, list[dict]]:
    """`predict_image_pairs` then `score_image_pairs`: (the report (see the module docstring), `theta_sweep`'s rows);
    with `thetas`, the report also holds the sweep's summaries (report["theta_sweep"]); with `reversed_order`, the
    set's pairs with their images exchanged (reverse_pair_set: the same features file, a matches file of its own)."""
    t0 = time.perf_counter()
    if thetas:
        check_sweep_thetas(describe_matcher(matcher), thetas)  # before anything runs
    pair_set = read_image_pair_set(data)
    if reversed_order:
        pair_set = reverse_pair_set(pair_set)
    run, info = predict_image_pairs(pair_set, matcher, features_path, matches_path, resize, batch_size, progress)
    t1 = time.perf_counter()
    per_pair, summary = score_image_pairs(pair_set, features_path, matches_path, threshold, RANSAC, ransac_threshold,
                                          auc_thresholds)
    notices = list(run["notices"])
    if run["skipped"]:
        notices.append(f"scored {run['skipped']} stored pairs of {matches_path} (the matcher ran on {run['matched']})")
    sweep = theta_sweep(pair_set, features_path, matches_path, thetas, threshold, ransac_threshold, auc_thresholds)
    summary["features_ms_per_image"] = 1000 * run["seconds"]["features"] / max(1, run["extracted"])
    summary["match_ms_per_pair"] = 1000 * run["seconds"]["matching"] / max(1, run["matched"])
    return {"kind": "homography", "evaluation": "image-pairs", "matcher": info.pop("name"),
            "matcher_info": info, "data": str(pair_set.root), "data_sha256": pair_set.fingerprint,
            "pair_order": pair_set.pair_order,
            "notices": notices, "features_h5": str(features_path), "predictions": str(matches_path),
            "predictions_reused": run["skipped"], "match_pairs": run,
            "settings": {"threshold_px": threshold, "positive_px": POSITIVE_PX, "negative_px": NEGATIVE_PX,
                         "ransac": RANSAC, "ransac_threshold_px": ransac_threshold,
                         "auc_thresholds_px": list(auc_thresholds), "batch_size": batch_size},
            "summary": summary, **({"theta_sweep": [{"theta": r["theta"], **r["summary"]} for r in sweep]} if thetas else {}),
            "time_s": time.perf_counter() - t0, "predict_s": t1 - t0, "per_pair": per_pair}, sweep
