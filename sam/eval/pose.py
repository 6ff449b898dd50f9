"""Relative pose evaluation (DESIGN.md "Pose evaluation", the SuperGlue protocol) for SAM and the baselines.

Per pair: matches -> essential matrix by RANSAC on K-normalised points (threshold = 1 px / mean focal,
confidence 0.99999) -> cv2.recoverPose -> error = max(angle(R), angle(t)) (t up to sign). Over pairs: exact
AUC (`pose_auc`) and approximate AUC (`approximate_auc`) at 5/10/20 degrees, precision (matches with
squared symmetric epipolar distance < 5e-4 in normalised coordinates) and matching score (correct matches /
keypoints of image 0).

RANSAC draws the same samples for a pair whatever ran before (OpenCV seeds its generator on each call). With several seeds
(`seeds`), each pair is estimated once per seed and every AUC is the mean of the per-seed AUCs: the spread that the
sample draw alone puts into a difference between matchers shrinks, which one fixed draw per pair cannot show.

Pairs come from a SuperGlue pairs file (`name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)`, as YFCC / ScanNet)
or from a MegaDepth index (`sam.data.megadepth`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..cancel import check_cancelled
from ..features.base import pair_input
from ..io import hloc
from .metrics import approximate_auc, check_sweep_thetas, matcher_info_at, matches_above, pose_auc

THRESHOLDS = (5, 10, 20)
EPIPOLAR_THRESHOLD = 5e-4
RANSAC_METHODS = {"ransac": cv2.RANSAC, "lmeds": cv2.LMEDS, "magsac": cv2.USAC_MAGSAC}


# ---------------------------------------------------------------- pairs files
@dataclass
class PosePair:
    name0: str
    name1: str
    rot0: int
    rot1: int
    K0: np.ndarray      # [3, 3] of the original images
    K1: np.ndarray
    T_0to1: np.ndarray  # [4, 4]


def parse_pose_pairs(text: str, source: str = "pairs file") -> list[PosePair]:
    """SuperGlue pairs with ground truth: 38 columns per line; '#' comments and blank lines are skipped."""
    pairs = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cols = line.split()
        if len(cols) != 38:
            raise ValueError(f"{source} line {lineno}: expected 38 columns (name0 name1 rot0 rot1 K0(9) K1(9) "
                             f"T_0to1(16)), got {len(cols)}")
        try:
            rot0, rot1 = int(cols[2]), int(cols[3])
            vals = np.array(cols[4:], np.float64)
        except ValueError:
            raise ValueError(f"{source} line {lineno}: rotations must be integers and K / T numbers") from None
        if not np.isfinite(vals).all():
            raise ValueError(f"{source} line {lineno}: K / T hold non-finite numbers")
        if rot0 % 4 != rot0 or rot1 % 4 != rot1:
            raise ValueError(f"{source} line {lineno}: rotations are quarter turns in 0..3, got {rot0} {rot1}")
        pairs.append(PosePair(cols[0], cols[1], rot0, rot1, vals[:9].reshape(3, 3), vals[9:18].reshape(3, 3),
                              vals[18:].reshape(4, 4)))
    if not pairs:
        raise ValueError(f"{source} holds no pairs")
    return pairs


def read_pose_pairs(path) -> list[PosePair]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pairs file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path} is not a text pairs file") from None
    return parse_pose_pairs(text, str(path))


def format_pose_pairs(pairs: list[PosePair]) -> str:
    """The 38-column text that parse_pose_pairs reads."""
    def nums(a):
        return " ".join(repr(float(v)) for v in np.asarray(a).ravel())
    return "".join(f"{p.name0} {p.name1} {p.rot0} {p.rot1} {nums(p.K0)} {nums(p.K1)} {nums(p.T_0to1)}\n" for p in pairs)


def swap_pose_pair(p: PosePair) -> PosePair:
    """The same pair in the other order: images, rotations and intrinsics exchanged, T_0to1 inverted."""
    return PosePair(p.name1, p.name0, p.rot1, p.rot0, p.K1, p.K0, np.linalg.inv(p.T_0to1))


# ---------------------------------------------------------------- geometry
def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    return np.diag([sx, sy, 1.0]) @ np.asarray(K, np.float64)


def rotate_intrinsics(K: np.ndarray, size: tuple[int, int], rot: int) -> np.ndarray:
    """Intrinsics after np.rot90(image, rot) (counter-clockwise quarter turns); size = (W, H) before rotating."""
    w, h = size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    rot %= 4
    if rot == 0:
        return np.array(K, np.float64)
    if rot == 1:
        return np.array([[fy, 0, cy], [0, fx, w - 1 - cx], [0, 0, 1.0]])
    if rot == 2:
        return np.array([[fx, 0, w - 1 - cx], [0, fy, h - 1 - cy], [0, 0, 1.0]])
    return np.array([[fy, 0, h - 1 - cy], [0, fx, cx], [0, 0, 1.0]])


def rotate_pose_inplane(T_cam_from_x: np.ndarray, rot: int) -> np.ndarray:
    """The camera frame turned with the image: rot counter-clockwise quarter turns (np.rot90)."""
    a = np.deg2rad((0, 270, 180, 90)[rot % 4])
    Rz = np.eye(4)
    Rz[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return np.round(Rz, 12) @ T_cam_from_x


def normalise(kpts: np.ndarray, K: np.ndarray) -> np.ndarray:
    return (np.asarray(kpts, np.float64) - K[[0, 1], [2, 2]][None]) / K[[0, 1], [0, 1]][None]


def estimate_relative_pose(kpts0, kpts1, K0, K1, threshold_px: float = 1.0, confidence: float = 0.99999,
                           method: str = "ransac", seed: int = 0):
    """(R [3, 3], t [3], inliers [n] bool) from matched pixels, or None with fewer than 5 matches / no model.
    The threshold in pixels becomes threshold / mean(fx0, fy0, fx1, fy1) on normalised points. OpenCV's RANSAC
    seeds its own generator on every call (cv2.setRNGSeed does not reach it), so a pair always gets the same draw;
    `seed` > 0 gives it another one by handing OpenCV the matches in a seeded order (seed 0: the order given)."""
    if method not in RANSAC_METHODS:
        raise ValueError(f"unknown RANSAC method '{method}': {', '.join(RANSAC_METHODS)}")
    if len(kpts0) < 5:
        return None
    f_mean = np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]])
    p0, p1 = normalise(kpts0, K0), normalise(kpts1, K1)
    order = np.random.default_rng(seed).permutation(len(p0)) if seed else np.arange(len(p0))
    p0, p1 = p0[order], p1[order]
    try:
        E, mask = cv2.findEssentialMat(p0, p1, np.eye(3), method=RANSAC_METHODS[method], prob=confidence,
                                       threshold=threshold_px / f_mean)
    except cv2.error:  # OpenCV asserts on some degenerate samples (solvePoly): no model, like E is None
        return None
    if E is None or mask is None:
        return None
    best, ret = 0, None
    for E_k in np.split(E, len(E) // 3):  # findEssentialMat may return several solutions stacked
        n, R, t, _ = cv2.recoverPose(E_k, p0, p1, np.eye(3), 1e9, mask=mask.copy())
        if n > best:
            inliers = np.zeros(len(order), bool)
            inliers[order] = mask.ravel() > 0  # back in the order given
            best, ret = n, (R, t[:, 0], inliers)
    return ret


def angle_error_mat(R1, R2) -> float:
    cos = (np.trace(np.asarray(R1).T @ np.asarray(R2)) - 1) / 2
    return float(np.rad2deg(np.abs(np.arccos(np.clip(cos, -1.0, 1.0)))))


def angle_error_vec(v1, v2) -> float:
    n = np.linalg.norm(v1) * np.linalg.norm(v2)
    if n == 0:
        return 0.0 if np.linalg.norm(v1) == np.linalg.norm(v2) else 90.0
    return float(np.rad2deg(np.arccos(np.clip(np.dot(v1, v2) / n, -1.0, 1.0))))


def pose_error(T_0to1, R, t) -> tuple[float, float]:
    """(rotation error, translation direction error) in degrees; t's sign is not observable from E."""
    T_0to1 = np.asarray(T_0to1, np.float64)
    err_t = angle_error_vec(t, T_0to1[:3, 3])
    err_t = min(err_t, 180 - err_t)
    if np.linalg.norm(T_0to1[:3, 3]) < 1e-12:  # pure rotation: the direction is undefined
        err_t = 0.0
    return angle_error_mat(R, T_0to1[:3, :3]), err_t


def epipolar_errors(kpts0, kpts1, T_0to1, K0, K1) -> np.ndarray:
    """Squared symmetric epipolar distance of each match in normalised coordinates (SuperGlue). -> [n]."""
    if len(kpts0) == 0:
        return np.zeros(0)
    p0 = np.concatenate([normalise(kpts0, K0), np.ones((len(kpts0), 1))], 1)
    p1 = np.concatenate([normalise(kpts1, K1), np.ones((len(kpts1), 1))], 1)
    t0, t1, t2 = T_0to1[:3, 3]
    E = np.array([[0, -t2, t1], [t2, 0, -t0], [-t1, t0, 0]]) @ T_0to1[:3, :3]
    Ep0 = p0 @ E.T
    p1Ep0 = np.sum(p1 * Ep0, -1)
    Etp1 = p1 @ E
    with np.errstate(divide="ignore", invalid="ignore"):
        d = p1Ep0 ** 2 * (1.0 / (Ep0[:, 0] ** 2 + Ep0[:, 1] ** 2) + 1.0 / (Etp1[:, 0] ** 2 + Etp1[:, 1] ** 2))
    return np.nan_to_num(d, nan=np.inf)


# ---------------------------------------------------------------- one pair, many pairs
def evaluate_pose_pair(kpts0, kpts1, matches0, K0, K1, T_0to1, threshold_px: float = 1.0,
                       confidence: float = 0.99999, method: str = "ransac", seeds: int = 1) -> dict:
    """Metrics of one pair from its keypoints [M, 2], [N, 2] and matches0 [M] (-1 unmatched). The pose, its
    error and inliers are those of RANSAC seed 0; with `seeds` > 1, "seed_errors" holds the error of seeds 0 .. seeds-1."""
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, not {seeds}")
    matches0 = np.asarray(matches0)
    idx0 = np.nonzero(matches0 >= 0)[0]
    m0 = np.asarray(kpts0, np.float64)[idx0]
    m1 = np.asarray(kpts1, np.float64)[matches0[idx0]]
    correct = epipolar_errors(m0, m1, np.asarray(T_0to1, np.float64), K0, K1) < EPIPOLAR_THRESHOLD
    estimates = []  # (err_R, err_t, inliers) of each seed
    for seed in range(seeds):
        ret = estimate_relative_pose(m0, m1, K0, K1, threshold_px, confidence, method, seed)
        if ret is None:
            estimates.append((float("inf"), float("inf"), 0))
        else:
            R, t, inliers = ret
            estimates.append((*pose_error(T_0to1, R, t), int(inliers.sum())))
    err_R, err_t, n_inliers = estimates[0]
    n_kpts0 = len(kpts0)
    rec = {"keypoints0": int(n_kpts0), "keypoints1": int(len(kpts1)), "matches": int(len(idx0)),
           "correct": int(correct.sum()), "precision": float(correct.mean()) if len(correct) else 0.0,
           "matching_score": float(correct.sum() / n_kpts0) if n_kpts0 else 0.0,
           "inliers": n_inliers, "err_R": err_R, "err_t": err_t, "error": max(err_R, err_t)}
    if seeds > 1:
        rec["seed_errors"] = [max(e_R, e_t) for e_R, e_t, _ in estimates]
    return rec


def seed_errors(per_pair: list[dict]) -> np.ndarray:
    """The pose error of each pair under each RANSAC seed: [n, seeds] ("seed_errors", else the one "error"; a
    failed estimate, stored as null in a JSON report, is infinite). ValueError when pairs hold different numbers of seeds."""
    rows = [p["seed_errors"] if "seed_errors" in p else [p["error"]] for p in per_pair]
    if not rows:
        return np.zeros((0, 1))
    if len({len(r) for r in rows}) > 1:
        raise ValueError("the pairs were scored with different numbers of RANSAC seeds")
    return np.array([[np.inf if e is None else float(e) for e in r] for r in rows], dtype=np.float64)


def seed_mean_auc(errors: np.ndarray, thresholds=THRESHOLDS, auc=pose_auc) -> list[float]:
    """`auc` (pose_auc or approximate_auc) of each seed's errors, averaged over the seeds: [n, seeds] -> [thresholds]."""
    return [float(a) for a in np.mean([auc(errors[:, s], thresholds) for s in range(errors.shape[1])], axis=0)]


def summarize_pose(per_pair: list[dict], thresholds=THRESHOLDS) -> dict:
    """Exact and approximate AUC (percent) at each threshold (the mean over RANSAC seeds where pairs hold several),
    mean precision and matching score (percent)."""
    errors = seed_errors(per_pair)
    exact = seed_mean_auc(errors, thresholds, pose_auc)
    approx = seed_mean_auc(errors, thresholds, approximate_auc)
    mean = lambda k: float(100 * np.mean([p[k] for p in per_pair])) if per_pair else 0.0  # noqa: E731
    return {"pairs": len(per_pair),
            "auc": {f"{t}": 100 * a for t, a in zip(thresholds, exact)},
            "approx_auc": {f"{t}": 100 * a for t, a in zip(thresholds, approx)},
            "precision": mean("precision"), "matching_score": mean("matching_score"),
            "matches_per_pair": float(np.mean([p["matches"] for p in per_pair])) if per_pair else 0.0,
            "failed_estimates": int(sum(not np.isfinite(p["error"]) for p in per_pair)),
            "ransac_seeds": int(errors.shape[1])}


# ---------------------------------------------------------------- sources of pairs
@dataclass
class PoseSample:
    """One pair ready for matching: grayscale images as used, their intrinsics, the relative pose."""

    name0: str
    name1: str
    image0: np.ndarray
    image1: np.ndarray
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray


def reverse_samples(samples) -> Iterator[PoseSample]:
    """Each sample in the other image order: images, names and intrinsics exchanged, T_0to1 inverted
    (swap_pose_pair's change, on samples of any source)."""
    for s in samples:
        yield PoseSample(s.name1, s.name0, s.image1, s.image0, s.K1, s.K0, np.linalg.inv(s.T_0to1))


def _load_resized(path: Path, resize: int | None):
    from ..io.images import read_image, resize_long_side

    img = read_image(path, grayscale=True)
    small, _ = resize_long_side(img, resize)
    return img.shape[1], img.shape[0], small


def pairs_file_samples(pairs: list[PosePair], image_dir, resize: int | None, skipped: list) -> Iterator[PoseSample]:
    """Samples of a SuperGlue pairs file; K is scaled to the resized image as SuperGlue does, EXIF
    rotations turn the image, K and T. Unreadable images go to `skipped` as (name0, name1, reason)."""
    from ..io.images import ImageError

    image_dir = Path(image_dir)
    for p in pairs:
        try:
            views = []
            for name, K, rot in ((p.name0, p.K0, p.rot0), (p.name1, p.K1, p.rot1)):
                w, h, img = _load_resized(image_dir / name, resize)
                K = scale_intrinsics(K, img.shape[1] / w, img.shape[0] / h)
                if rot:
                    K = rotate_intrinsics(K, (img.shape[1], img.shape[0]), rot)
                    img = np.ascontiguousarray(np.rot90(img, rot))
                views.append((img, K))
        except ImageError as e:
            skipped.append((p.name0, p.name1, str(e)))
            continue
        T = np.asarray(p.T_0to1, np.float64)
        if p.rot0 or p.rot1:
            T = rotate_pose_inplane(T, p.rot1) @ np.linalg.inv(rotate_pose_inplane(np.eye(4), p.rot0))
        yield PoseSample(p.name0, p.name1, views[0][0], views[1][0], views[0][1], views[1][1], T)


def megadepth_samples(index, root=None, resize: int | None = 960, max_pairs: int | None = None,
                      skipped: list | None = None) -> Iterator[PoseSample]:
    """Samples of a MegaDepth index (poses and COLMAP intrinsics, converted to the pixels of the resized images)."""
    from ..data.depth import relative_pose
    from ..data.megadepth import load_view, read_index
    from ..io.images import ImageError

    data = read_index(index)
    root = Path(root or data["root"])
    if not root.is_dir():
        raise FileNotFoundError(f"MegaDepth root not found: {root}")
    pairs = data["pairs"][:max_pairs] if max_pairs else data["pairs"]
    for a, b in pairs:
        n0, n1 = str(data["image_paths"][a]), str(data["image_paths"][b])
        try:
            img0, K0, _ = load_view(root, n0, data["intrinsics"][a], resize)
            img1, K1, _ = load_view(root, n1, data["intrinsics"][b], resize)
        except ImageError as e:
            if skipped is not None:
                skipped.append((n0, n1, str(e)))
            continue
        yield PoseSample(n0, n1, img0, img1, K0, K1, relative_pose(data["poses"][a], data["poses"][b]))


# ---------------------------------------------------------------- the evaluation: predict -> h5 -> score
PREDICTION_KEYS = ("keypoints0", "keypoints1", "matches0", "K0", "K1", "T_0to1", "image_size0", "image_size1")
SCORES_KEY = "matching_scores0"  # stored since --thetas; older predictions files lack it


def predict_pose(samples, matcher, extractor, predictions, attrs: dict | None = None, progress=None) -> dict:
    """Features of `extractor` and matches of `matcher` (sam.eval.baselines.EvalMatcher) for every sample, into the
    h5 `predictions`: one group per pair (in sample order) with keypoints0/1 (pixels of the evaluated images),
    matches0, matching_scores0, K0, K1, T_0to1, image_size0/1 and the names; root `attrs` record what made it. An
    image in many pairs is extracted once. `progress(name0, name1)` after each pair. -> seconds per stage."""
    import zlib
    from collections import OrderedDict

    timings = {"features": 0.0, "matching": 0.0}
    memo: OrderedDict = OrderedDict()

    def features(name, image):
        key = (name, image.shape, zlib.crc32(image.tobytes()))
        if key not in memo:
            memo[key] = extractor.extract(image)
            if len(memo) > 64:
                memo.popitem(last=False)
        return memo[key]

    writer = hloc.H5Committer(Path(predictions), dict(attrs or {}))
    try:
        for i, s in enumerate(samples):
            check_cancelled()
            t = time.perf_counter()
            f0, f1 = features(s.name0, s.image0), features(s.name1, s.image1)
            timings["features"] += time.perf_counter() - t
            t = time.perf_counter()
            out = matcher(pair_input(f0, f1))
            matches0, scores0 = (out[k][0].cpu().numpy() for k in ("matches0", SCORES_KEY))
            timings["matching"] += time.perf_counter() - t
            writer.add(f"{i:07d}", {"keypoints0": f0.keypoints, "keypoints1": f1.keypoints,
                                    "matches0": matches0.astype(np.int64), SCORES_KEY: scores0.astype(np.float32),
                                    "K0": s.K0, "K1": s.K1, "T_0to1": s.T_0to1,
                                    "image_size0": np.array(f0.image_size), "image_size1": np.array(f1.image_size),
                                    "name0": np.bytes_(s.name0.encode()), "name1": np.bytes_(s.name1.encode())})
            writer.maybe_commit()
            if progress:
                progress(s.name0, s.name1)
    finally:
        writer.commit()
    return timings


def score_pose(predictions, threshold_px: float = 1.0, confidence: float = 0.99999, method: str = "ransac",
               seeds: int = 1, min_score: float | None = None, select=None) -> tuple[list[dict], float]:
    """(per-pair records, RANSAC seconds) of stored predictions: no extractor or matcher runs, so re-scoring with
    another RANSAC setting or more seeds is cheap. `min_score`: only the stored matches scored above it count
    (`pose_theta_sweep`); `select(matches0, scores0) -> matches0`, another rule on the stored matches in its place."""
    per_pair, t_ransac = [], 0.0
    with hloc.open_h5(predictions) as f:
        for key in sorted(f):
            check_cancelled()
            g = f[key]
            if any(k not in g for k in PREDICTION_KEYS):
                raise ValueError(f"{predictions}: pair {key} is incomplete")
            d = {k: np.asarray(g[k][()]) for k in PREDICTION_KEYS}
            if min_score is not None or select is not None:
                if SCORES_KEY not in g:
                    raise ValueError(f"{predictions} holds no match scores (it was written before they were stored): "
                                     "run the matcher again to score other thresholds")
                rule = select or (lambda m, sc: matches_above(m, sc, min_score))
                d["matches0"] = rule(d["matches0"], np.asarray(g[SCORES_KEY][()]))
            t = time.perf_counter()
            rec = evaluate_pose_pair(d["keypoints0"], d["keypoints1"], d["matches0"], d["K0"], d["K1"], d["T_0to1"],
                                     threshold_px, confidence, method, seeds)
            t_ransac += time.perf_counter() - t
            rec.update(name0=g["name0"][()].decode(), name1=g["name1"][()].decode(),
                       image_size0=[int(v) for v in d["image_size0"]], image_size1=[int(v) for v in d["image_size1"]])
            per_pair.append(rec)
    return per_pair, t_ransac


def pose_theta_sweep(predictions, thetas, threshold_px: float = 1.0, confidence: float = 0.99999,
                     method: str = "ransac", seeds: int = 1) -> list[dict]:
    """[{"theta", "per_pair"}] of the stored matches at each θ of `thetas` (each ≥ the run's:
    sam.eval.metrics.check_sweep_thetas): the per-pair records a run at each θ would give, without matching again."""
    return [{"theta": float(t), "per_pair": score_pose(predictions, threshold_px, confidence, method, seeds,
                                                      min_score=t)[0]} for t in thetas]


def evaluate_pose(samples, matcher, extractor, threshold_px: float = 1.0, confidence: float = 0.99999,
                  method: str = "ransac", progress=None, predictions=None, attrs: dict | None = None,
                  seeds: int = 1, thetas=()) -> tuple[list[dict], dict, list[dict]]:
    """`predict_pose` into `predictions` (default: a temporary file, removed after), then `score_pose`. An existing
    `predictions` file of the same run (its root `attrs`) is scored again without reading a sample or running the
    matcher; one of another run is refused. With `thetas` (SAM or LightGlue; each ≥ the run's threshold), the
    stored matches are also scored at each θ (`pose_theta_sweep`). -> (per-pair records, seconds per stage, the
    sweep's [{"theta", "per_pair"}])."""
    import contextlib
    import tempfile

    if thetas:
        check_sweep_thetas({**matcher.info, "name": matcher.name}, thetas, "--match-threshold")  # before anything runs
    if predictions is not None and Path(predictions).exists():
        hloc.check_predictions(predictions, attrs or {})
        # the sweep first: a file written before scores were stored is refused at its first pair, not after a full scoring
        sweep = pose_theta_sweep(predictions, thetas, threshold_px, confidence, method, seeds)
        per_pair, t_ransac = score_pose(predictions, threshold_px, confidence, method, seeds)
        return per_pair, {"features": 0.0, "matching": 0.0, "ransac": t_ransac}, sweep
    with contextlib.ExitStack() as stack:
        if predictions is None:
            predictions = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sam-pose-"))) / "pose.h5"
        timings = predict_pose(samples, matcher, extractor, predictions, attrs, progress)
        if not Path(predictions).exists():  # every sample was skipped: nothing was written
            return [], {**timings, "ransac": 0.0}, []
        per_pair, timings["ransac"] = score_pose(predictions, threshold_px, confidence, method, seeds)
        sweep = pose_theta_sweep(predictions, thetas, threshold_px, confidence, method, seeds)
    return per_pair, timings, sweep


def pose_report(per_pair: list[dict], skipped: list, timings: dict, settings: dict, sweep=()) -> dict:
    """The JSON report: settings (matcher, features, image size, RANSAC method / threshold / confidence),
    the summary, the θ sweep's summaries (when there is one), skipped pairs, and one record per pair."""
    sizes = sorted({tuple(p[k]) for p in per_pair for k in ("image_size0", "image_size1") if k in p})
    rows = [{"theta": row["theta"], **summarize_pose(row["per_pair"])} for row in sweep]
    return {"task": "pose", **settings, "image_sizes": [list(s) for s in sizes], "summary": summarize_pose(per_pair),
            **({"theta_sweep": rows} if rows else {}), "skipped": [list(s) for s in skipped],
            "timings_s": {k: round(v, 3) for k, v in timings.items()}, "per_pair": per_pair}


def sweep_reports(settings: dict, skipped: list, sweep) -> list[dict]:
    """One whole report per θ of the sweep (`pose_theta_sweep`) of a run of `settings` (pose_report's), as a run at
    that θ would write it but for its timings, and saying where it was swept from: what `samcli eval compare` reads,
    without matching at each θ."""
    info = settings["matcher_info"]
    run = check_sweep_thetas({**info, "name": settings["matcher"]}, [row["theta"] for row in sweep])
    return [pose_report(row["per_pair"], skipped, {}, {**settings, "matcher_info": matcher_info_at(info, row["theta"]),
                                                       "swept_from_threshold": run}) for row in sweep]
