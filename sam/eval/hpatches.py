"""HPatches image matching (paper Figure 5), D2-Net protocol.

Layout: ROOT/<seq>/1.ppm .. 6.ppm and H_1_2 .. H_1_6 (3x3 text, image 1 -> image k), `i_*` sequences
change illumination, `v_*` viewpoint. Image 1 is matched against 2..6 with any matcher; per pair the
accuracy at t px is the fraction of matches with |H p1 - pk| <= t (0 for a pair without matches); MMA is
its mean over pairs, for thresholds 1..10 px, per split (illumination, viewpoint, overall). We also report
the AUC of the corner error of the RANSAC homography (corners of image 1) at 1 / 3 / 5 px.

D2-Net leaves out 8 sequences whose images exceed 1200x1600 (108 remain: 52 i, 56 v); so do we by default.
"""
from __future__ import annotations

import contextlib
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ..cancel import check_cancelled
from ..features import Features
from ..features.base import pair_input, require_descriptor_dim
from ..geometry import homography_corner_error
from ..io import hloc
from ..io.images import read_image, resize_long_side
from .homography import estimate_homography
from .metrics import mean_matching_accuracy, pose_auc, reprojection_errors

D2NET_EXCLUDED = ("i_contruction", "i_crownnight", "i_dc", "i_pencils", "i_whitebuilding",
                  "v_artisans", "v_astronautis", "v_talent")
MMA_THRESHOLDS = tuple(range(1, 11))
AUC_THRESHOLDS = (1, 3, 5)
SPLITS = {"overall": ("i", "v"), "illumination": ("i",), "viewpoint": ("v",)}
IMAGE_EXTS = (".ppm", ".png", ".jpg", ".jpeg", ".pgm")


def _image_path(seq: Path, k: int) -> Path:
    for ext in IMAGE_EXTS:
        p = seq / f"{k}{ext}"
        if p.is_file():
            return p
    raise FileNotFoundError(f"HPatches sequence {seq.name} has no image {k}.ppm")


def read_homography(path) -> np.ndarray:
    """A 3x3 homography from a whitespace-separated text file (HPatches' H_1_k) or an OpenCV
    FileStorage .xml/.yml (e.g. opencv's H1to3p.xml; the first matrix node is read)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing homography file {path}")
    if path.suffix.lower() in (".xml", ".yml", ".yaml"):
        H = _read_opencv_matrix(path)
    else:
        try:
            H = np.loadtxt(path, dtype=np.float64)
        except ValueError as e:
            raise ValueError(f"{path} is not a 3x3 homography: {e}") from e
    if H.shape != (3, 3) or not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-12:
        raise ValueError(f"{path} is not an invertible 3x3 homography")
    return H


def _read_opencv_matrix(path: Path) -> np.ndarray:
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise ValueError(f"{path} is not an OpenCV matrix file") from e
    try:
        root = fs.root()
        for name in root.keys():
            mat = root.getNode(name).mat()
            if mat is not None:
                return np.asarray(mat, np.float64)
    finally:
        fs.release()
    raise ValueError(f"{path} holds no matrix")


def list_sequences(root, exclude=D2NET_EXCLUDED) -> list[Path]:
    """The i_* / v_* sequence folders of an HPatches root, sorted, each checked for its 6 images and 5 H."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"HPatches root not found: {root}")
    seqs = sorted(p for p in root.iterdir() if p.is_dir() and p.name[:2] in ("i_", "v_") and p.name not in set(exclude))
    if not seqs:
        raise ValueError(f"{root} holds no HPatches sequences (folders named i_* or v_*)")
    for seq in seqs:
        for k in range(1, 7):
            _image_path(seq, k)
        for k in range(2, 7):
            if not (seq / f"H_1_{k}").is_file():
                raise FileNotFoundError(f"HPatches sequence {seq.name} has no H_1_{k}")
    return seqs


def extract(extractor, path: Path, resize: int | None = None) -> Features:
    """Features of one image in its original pixels (extracted at `resize` long side when given)."""
    gray = read_image(path, grayscale=True)
    h, w = gray.shape[:2]
    small, scale = resize_long_side(gray, resize)
    feats = extractor.extract(small)
    return feats.scaled(1 / scale, 1 / scale, (w, h)) if scale != 1.0 else feats


def match_features(matcher, f0: Features, f1: Features) -> np.ndarray:
    """matches0 [M] of one pair with a `sam.eval.baselines` matcher (batch of one)."""
    if len(f0) == 0 or len(f1) == 0:
        return np.full(len(f0), -1, np.int64)

    return matcher(pair_input(f0, f1))["matches0"][0].numpy().astype(np.int64)


def summarize_hpatches(per_pair: list[dict], thresholds=MMA_THRESHOLDS, auc_thresholds=AUC_THRESHOLDS) -> dict:
    """Per split: MMA (percent) at each threshold, corner-error AUCs (percent), mean matches and keypoints."""
    out = {}
    for split, kinds in SPLITS.items():
        rows = [p for p in per_pair if p["kind"] in kinds]
        mma = mean_matching_accuracy([p["errors"] for p in rows], thresholds)
        auc = pose_auc([p["corner_error"] for p in rows], auc_thresholds) if rows else [0.0] * len(auc_thresholds)
        out[split] = {"pairs": len(rows), "sequences": len({p["sequence"] for p in rows}),
                      "mma": {str(t): 100 * v for t, v in zip(thresholds, mma)},
                      **{f"auc@{t}px": 100 * a for t, a in zip(auc_thresholds, auc)},
                      "matches_per_pair": float(np.mean([p["matches"] for p in rows])) if rows else 0.0,
                      "keypoints_per_image": float(np.mean([p["keypoints0"] for p in rows])) if rows else 0.0}
    return out


PREDICTIONS_FORMAT = "sam-hpatches-predictions"


def predict_hpatches(seqs: list[Path], matcher, extractor, predictions, resize: int | None = None, attrs: dict | None = None,
                     progress=None) -> dict:
    """Features and matches of image 1 against 2..6 of every sequence into the h5 `predictions`: one group
    `<seq>/<k>` per pair with keypoints0/1 (original pixels), matches0, H_0to1 (the sequence's ground truth) and
    image_size0; root `attrs` record what made it. `progress(seq_name)` after each sequence. -> matching seconds."""
    writer = hloc.H5Committer(Path(predictions), dict(attrs or {}))
    t_match = 0.0
    try:
        for seq in seqs:
            check_cancelled()
            f1 = extract(extractor, _image_path(seq, 1), resize)
            for k in range(2, 7):
                fk = extract(extractor, _image_path(seq, k), resize)
                t = time.perf_counter()
                m0 = match_features(matcher, f1, fk)
                t_match += time.perf_counter() - t
                writer.add(f"{seq.name}/{k}", {"keypoints0": f1.keypoints, "keypoints1": fk.keypoints, "matches0": m0,
                                               "H_0to1": read_homography(seq / f"H_1_{k}"),
                                               "image_size0": np.array(f1.image_size)})
            writer.maybe_commit()
            if progress:
                progress(seq.name)
    finally:
        writer.commit()
    return {"matching": t_match}


def score_hpatches(predictions, thresholds=MMA_THRESHOLDS, auc_thresholds=AUC_THRESHOLDS, ransac: str = "ransac",
                   ransac_threshold: float = 3.0) -> tuple[list[dict], dict]:
    """(per-pair rows, summary) of stored predictions: no extractor or matcher runs."""
    per_pair = []
    with hloc.open_h5(predictions) as f:
        for seq in sorted(f):
            for k in sorted(f[seq], key=int):
                check_cancelled()
                g = f[seq][k]
                d = {key: np.asarray(g[key]) for key in ("keypoints0", "keypoints1", "matches0", "H_0to1", "image_size0")}
                errors = reprojection_errors(d["keypoints0"], d["keypoints1"], d["matches0"], d["H_0to1"])
                H_est, _ = estimate_homography(d["keypoints0"], d["keypoints1"], d["matches0"], ransac, ransac_threshold)
                per_pair.append({"sequence": seq, "kind": seq[0], "image": int(k),
                                 "keypoints0": len(d["keypoints0"]), "keypoints1": len(d["keypoints1"]),
                                 "matches": int(len(errors)), "errors": errors,
                                 "corner_error": homography_corner_error(H_est, d["H_0to1"], *d["image_size0"])})
    return per_pair, summarize_hpatches(per_pair, thresholds, auc_thresholds)


def evaluate_hpatches(root, matcher, extractor, resize: int | None = None, exclude=D2NET_EXCLUDED,
                      thresholds=MMA_THRESHOLDS, auc_thresholds=AUC_THRESHOLDS, ransac: str = "ransac",
                      ransac_threshold: float = 3.0, progress=None, predictions=None) -> dict:
    """Match image 1 against 2..6 in every sequence of `root` (`predict_hpatches` into the h5 `predictions`, default
    a temporary file), then score the file (`score_hpatches`). A kept `predictions` file of the same matcher,
    features and sequences is scored again without extracting or matching. `progress(seq_name)` per sequence."""
    seqs = list_sequences(root, exclude)
    require_descriptor_dim(extractor.descriptor_dim, matcher.input_dim, extractor.name, f"matcher '{matcher.name}'")
    notices = []
    if matcher.features and matcher.features != extractor.name:
        notices.append(f"matching {extractor.name} features with weights trained on {matcher.features}")
    attrs = {"sam_predictions": PREDICTIONS_FORMAT, "sam_matcher": matcher.name,
             "sam_matcher_info": json.dumps(matcher.info, sort_keys=True, default=str), "sam_features": extractor.name,
             "sam_max_keypoints": int(getattr(extractor, "max_keypoints", 0) or 0), "sam_resize": int(resize or 0),
             "sam_sequences": json.dumps([str(s.resolve()) for s in seqs])}
    t0, t_match, reused = time.perf_counter(), 0.0, False
    kept = predictions is not None
    with contextlib.ExitStack() as stack:
        if not kept:
            predictions = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sam-hpatches-"))) / "hpatches.h5"
        if Path(predictions).exists():
            hloc.check_predictions(predictions, attrs)
            reused = True
            notices.append(f"scored the stored predictions of {predictions} (no matcher ran)")
        else:
            t_match = predict_hpatches(seqs, matcher, extractor, predictions, resize, attrs, progress)["matching"]
        per_pair, summary = score_hpatches(predictions, thresholds, auc_thresholds, ransac, ransac_threshold)
    rows = [{**{k: v for k, v in p.items() if k != "errors"},
             "accuracy": {str(t): float((p["errors"] <= t).mean()) if len(p["errors"]) else 0.0 for t in thresholds}}
            for p in per_pair]
    excluded = sorted(set(exclude) & {p.name for p in Path(root).iterdir()})
    return {"kind": "hpatches", "matcher": matcher.name, "matcher_info": matcher.info, "root": str(root),
            "features": extractor.name, "max_keypoints": getattr(extractor, "max_keypoints", None), "resize": resize,
            "excluded_sequences": excluded, "notices": notices,
            "predictions": str(predictions) if kept else None, "predictions_reused": reused,
            "settings": {"mma_thresholds_px": list(thresholds), "auc_thresholds_px": list(auc_thresholds),
                         "ransac": ransac, "ransac_threshold_px": ransac_threshold, "error": "one-way |H p1 - pk|"},
            "summary": summary, "match_ms_per_pair": 1000 * t_match / max(1, len(per_pair)),
            "time_s": time.perf_counter() - t0, "per_pair": rows}


def plot_mma(reports: dict, path, title: str | None = None) -> Path:
    """Figure 5 style: MMA vs threshold, panels overall / illumination / viewpoint, one line per report.
    reports: {label: hpatches report (as returned or as loaded from JSON)}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.atomic import atomic_output

    if not reports:
        raise ValueError("nothing to plot")
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.0), sharey=True)
    for ax, split in zip(axes, ("overall", "illumination", "viewpoint")):
        for label, rep in reports.items():
            s = rep["summary"][split]
            ts = sorted(int(t) for t in s["mma"])
            ax.plot(ts, [s["mma"][str(t)] / 100 for t in ts], marker="o", ms=3.5, lw=1.6, label=label)
        ax.set_title(split.capitalize())
        ax.set_xlabel("threshold [px]")
        ax.set_xlim(1, 10)
        ax.set_ylim(0, 1)
        ax.set_xticks(range(1, 11))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("MMA")
    axes[0].legend(loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path
