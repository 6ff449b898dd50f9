"""Paired bootstrap of the differences between matchers scored on the same pairs (`samcli eval compare`).

The pairs are resampled with replacement, the same draw for every report, and the metric is computed as the
evaluation computes it, so a difference's interval holds what the choice of pairs does to it:
- homography reports (`eval homography`, `eval image-pairs`): F1 of the mean precision and mean recall over pairs,
  and the corner-error AUC at 10 px (sam.eval.metrics.summarize);
- pose reports (`eval pose`): the exact AUC at 5 / 10 / 20° of the pose error (sam.eval.metrics.pose_auc), the mean
  over RANSAC seeds for a report scored with several (`--ransac-seeds`): a pair's seeds are drawn with it.
Reports joined by commas are pooled: their pairs count as one set, as if one pair file held them all. A pair that
the pool holds in both image orders (a report and its `--reversed` twin) is one sample: both its rows are drawn
together, so that seeing a pair twice does not narrow the interval.
"""
from __future__ import annotations

import numpy as np

from .metrics import f1_score, pair_precision_recall, pose_auc
from .pose import THRESHOLDS as POSE_THRESHOLDS
from .pose import seed_errors, seed_mean_auc
from .report import load_report

HOMOGRAPHY_AUC_PX = 10  # the corner-error AUC compare reports beside F1 (the issue tables' column)


def _homography_rows(path: str, doc: dict) -> tuple[list, list, list]:
    kind = doc.get("kind", "homography")  # reports from before "kind" was written are homography reports
    rows = doc.get("per_pair")
    if kind != "homography" or not isinstance(rows, list) or "data" not in doc:
        raise ValueError(f"{path} is not an eval homography report" + (f" (kind: {kind})" if kind != "homography" else ""))
    try:
        values = [(*pair_precision_recall(p), _corner_error(p)) for p in rows]
        names = [tuple(p["pair"].split(" ")) for p in rows]
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{path} is not an eval homography report: a pair without {e}") from None
    return values, [doc["data"]] * len(rows), names


def _corner_error(row: dict) -> float:
    """A pair's homography corner error as summarize counts it: a failed estimate (null) never within a threshold,
    a row without the field (NaN) left out."""
    if "corner_error" not in row:
        return float("nan")
    return float("inf") if row["corner_error"] is None else float(row["corner_error"])


def _pose_rows(path: str, doc: dict) -> tuple[list, list, list]:
    rows = doc.get("per_pair")
    if doc.get("task") != "pose" or not isinstance(rows, list):
        raise ValueError(f"{path} is not an eval pose report")
    source = str(doc.get("megadepth_index") or doc.get("pairs"))
    try:
        errors = list(seed_errors(rows))  # each [seeds]
        return errors, [source] * len(rows), [(p["name0"], p["name1"]) for p in rows]
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path} is not an eval pose report: a pair without {e}") from None
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def report_kind(path: str) -> str:
    """"pose" for an `eval pose` report, else "homography" (checked when its rows are read)."""
    doc = load_report(path)
    return "pose" if isinstance(doc, dict) and doc.get("task") == "pose" else "homography"


def report_rows(reports: str, kind: str) -> tuple[np.ndarray, list]:
    """(values, ids) of one report or several joined by commas (their pairs pooled): per pair precision and recall
    [n, 2] (homography) or the pose error of each RANSAC seed [n, seeds] (pose), and (source, image 0, image 1) of
    each. ValueError, in one line, for a file that is not a report of `kind`, or pooled pose reports of different
    numbers of seeds."""
    read = _pose_rows if kind == "pose" else _homography_rows
    values, ids = [], []
    for path in reports.split(","):
        doc = load_report(path)
        v, sources, names = read(path, doc)
        values += v
        ids += [(s, *n) for s, n in zip(sources, names)]
    if not values:
        raise ValueError(f"{reports} holds no pairs")
    if len({np.shape(v) for v in values}) > 1:
        raise ValueError(f"{reports}: the pooled reports were scored with different numbers of RANSAC seeds")
    return np.asarray(values, dtype=float), ids


def f1_of_means(pr: np.ndarray) -> np.ndarray:
    """F1 (percent) of mean precision and mean recall over the second-to-last axis: [..., n, 2] -> [...]."""
    means = pr.mean(-2).reshape(-1, 2)
    return np.array([100 * f1_score(p, r) for p, r in means]).reshape(pr.shape[:-2])


def homography_metrics(rows: np.ndarray) -> np.ndarray:
    """[F1, corner-error AUC@10 px] (percent) of homography rows [n, 3] (precision, recall, corner error) as
    summarize computes them; the AUC is NaN where no row has a corner error."""
    errors = rows[:, 2][~np.isnan(rows[:, 2])]
    auc = 100 * pose_auc(errors, (HOMOGRAPHY_AUC_PX,))[0] if len(errors) else float("nan")
    return np.array([f1_of_means(rows[:, :2]), auc])


def pose_aucs(errors: np.ndarray) -> np.ndarray:
    """Exact pose AUC (percent) at 5 / 10 / 20°, the mean over RANSAC seeds: [n, seeds] -> [3]."""
    return 100 * np.asarray(seed_mean_auc(errors, POSE_THRESHOLDS, pose_auc))


def _pair_key(row_id: tuple) -> tuple:
    """A pair whatever its image order: (source, the two image names sorted)."""
    source, *names = row_id
    return (source, *sorted(names))


def resampled_rows(ids: list, draws: int, seed: int) -> list[np.ndarray]:
    """Row indices of each draw: the pairs resampled with replacement, the rows of one pair in either image order
    drawn together. Where every pair is one row, the draw is over the rows themselves."""
    groups: dict = {}
    for i, row_id in enumerate(ids):
        groups.setdefault(_pair_key(row_id), []).append(i)
    clusters = list(groups.values())
    pick = np.random.default_rng(seed).integers(0, len(clusters), (draws, len(clusters)))
    if len(clusters) == len(ids):  # clusters[k] == [k]
        return list(pick)
    return [np.concatenate([clusters[c] for c in row]) for row in pick]


def _bootstrap(base: str, others: list[str], kind: str, metric, draws: int, seed: int) -> tuple[dict, list[dict]]:
    """({name, value, sd, pairs, rows, draws} of BASE, [{name, value, diff, low, high}] of each OTHER), values of
    `metric` (a scalar or an array) on the rows of one kind."""
    if draws < 1:
        raise ValueError(f"draws must be at least 1, not {draws}")
    if not others:
        raise ValueError("nothing to compare with: give at least one other report")
    base_v, ids = report_rows(base, kind)
    loaded = []
    for name in others:
        v, other_ids = report_rows(name, kind)
        if other_ids != ids:
            raise ValueError(f"{name} is not scored on the same pairs as {base}")
        loaded.append((name, v))
    rows = resampled_rows(ids, draws, seed)
    boot = np.array([metric(base_v[i]) for i in rows])
    base_m = np.asarray(metric(base_v), dtype=float)
    out = []
    for name, v in loaded:
        diff = np.array([metric(v[i]) for i in rows]) - boot
        low, high = np.percentile(diff, [2.5, 97.5], axis=0)
        m = np.asarray(metric(v), dtype=float)
        out.append({"name": name, "value": m, "diff": m - base_m, "low": low, "high": high})
    pairs = len({_pair_key(i) for i in ids})
    return {"name": base, "value": base_m, "sd": boot.std(axis=0), "pairs": pairs, "rows": len(ids), "draws": draws}, out


def paired_bootstrap(base: str, others: list[str], draws: int = 4000, seed: int = 0) -> dict:
    """BASE's F1 and its bootstrap standard deviation, and each OTHER's F1 difference to BASE with its 95 %
    percentile interval over `draws` paired resamplings of the pairs (seed `seed`); the same of the corner-error
    AUC@10 px ("auc10..."), since F1 moves with how many keypoints there are and the homography's accuracy does not.
    Each name is a homography report or reports joined by commas. ValueError when an OTHER is not scored on BASE's
    pairs (same files, same order).

    {"base": {"name", "f1", "sd", "pairs", "rows", "draws", "auc10", "auc10_sd"},
     "others": [{"name", "f1", "diff", "low", "high", "auc10", "auc10_diff", "auc10_low", "auc10_high"}, ...]}"""
    b, rows = _bootstrap(base, others, "homography", homography_metrics, draws, seed)
    return {"base": {"name": b["name"], "f1": float(b["value"][0]), "sd": float(b["sd"][0]), "pairs": b["pairs"],
                     "rows": b["rows"], "draws": draws, "auc10": float(b["value"][1]), "auc10_sd": float(b["sd"][1])},
            "others": [{"name": r["name"], "f1": float(r["value"][0]), "diff": float(r["diff"][0]),
                        "low": float(r["low"][0]), "high": float(r["high"][0]), "auc10": float(r["value"][1]),
                        "auc10_diff": float(r["diff"][1]), "auc10_low": float(r["low"][1]),
                        "auc10_high": float(r["high"][1])} for r in rows]}


def paired_pose_bootstrap(base: str, others: list[str], draws: int = 4000, seed: int = 0) -> dict:
    """As paired_bootstrap, for pose reports: the AUC at 5 / 10 / 20° (lists of three) in place of F1.

    {"base": {"name", "auc", "sd", "pairs", "rows", "draws"}, "others": [{"name", "auc", "diff", "low", "high"}, ...]}"""
    b, rows = _bootstrap(base, others, "pose", pose_aucs, draws, seed)
    listed = lambda a: [float(x) for x in a]  # noqa: E731
    return {"base": {"name": b["name"], "auc": listed(b["value"]), "sd": listed(b["sd"]), "pairs": b["pairs"],
                     "rows": b["rows"], "draws": draws},
            "others": [{"name": r["name"], "auc": listed(r["value"]), "diff": listed(r["diff"]), "low": listed(r["low"]),
                        "high": listed(r["high"])} for r in rows]}
