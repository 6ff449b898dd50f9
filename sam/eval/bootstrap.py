"""Paired bootstrap of F1 differences between matchers scored on the same homography pairs (`samcli eval compare`).

The pairs are resampled with replacement, the same draw for every report, and F1 is computed as `samcli eval
homography` computes it (F1 of the mean precision and mean recall over pairs, sam.eval.metrics.summarize), so a
difference's interval holds what the choice of pairs does to it. Reports joined by commas are pooled: their pairs
count as one set, as if one pair file held them all.
"""
from __future__ import annotations

import numpy as np

from .metrics import f1_score, pair_precision_recall
from .report import load_report


def report_precision_recall(reports: str) -> tuple[np.ndarray, list]:
    """[n_pairs, 2] precision and recall of each pair of one `eval homography` report, or of several joined by
    commas (their pairs pooled), and what identifies the pairs (pair file and pair name of each). ValueError, in one
    line, for a file that is not a homography report."""
    pr, ids = [], []
    for path in reports.split(","):
        doc = load_report(path)
        kind = doc.get("kind", "homography")  # reports from before "kind" was written are homography reports
        rows = doc.get("per_pair")
        if kind != "homography" or not isinstance(rows, list) or "data" not in doc:
            raise ValueError(f"{path} is not an eval homography report" + (f" (kind: {kind})" if kind != "homography" else ""))
        try:
            pr += [pair_precision_recall(p) for p in rows]
            ids += [(doc["data"], p["pair"]) for p in rows]
        except (KeyError, TypeError) as e:
            raise ValueError(f"{path} is not an eval homography report: a pair without {e}") from None
    if not pr:
        raise ValueError(f"{reports} holds no pairs")
    return np.asarray(pr, dtype=float), ids


def f1_of_means(pr: np.ndarray) -> np.ndarray:
    """F1 (percent) of mean precision and mean recall over the second-to-last axis: [..., n, 2] -> [...]."""
    means = pr.mean(-2).reshape(-1, 2)
    return np.array([100 * f1_score(p, r) for p, r in means]).reshape(pr.shape[:-2])


def paired_bootstrap(base: str, others: list[str], draws: int = 4000, seed: int = 0) -> dict:
    """BASE's F1 and its bootstrap standard deviation, and each OTHER's F1 difference to BASE with its 95 %
    percentile interval over `draws` paired resamplings of the pairs (seed `seed`). Each name is a report or
    reports joined by commas. ValueError when an OTHER is not scored on BASE's pairs (same files, same order).

    {"base": {"name", "f1", "sd", "pairs", "draws"}, "others": [{"name", "f1", "diff", "low", "high"}, ...]}"""
    if draws < 1:
        raise ValueError(f"draws must be at least 1, not {draws}")
    if not others:
        raise ValueError("nothing to compare with: give at least one other report")
    base_pr, pairs = report_precision_recall(base)
    loaded = []
    for name in others:
        pr, other_pairs = report_precision_recall(name)
        if other_pairs != pairs:
            raise ValueError(f"{name} is not scored on the same pairs as {base}")
        loaded.append((name, pr))
    idx = np.random.default_rng(seed).integers(0, len(base_pr), (draws, len(base_pr)))
    boot = f1_of_means(base_pr[idx])
    base_f1 = float(f1_of_means(base_pr))
    rows = []
    for name, pr in loaded:
        diff = f1_of_means(pr[idx]) - boot
        low, high = np.percentile(diff, [2.5, 97.5])
        f1 = float(f1_of_means(pr))
        rows.append({"name": name, "f1": f1, "diff": f1 - base_f1, "low": float(low), "high": float(high)})
    return {"base": {"name": base, "f1": base_f1, "sd": float(boot.std()), "pairs": len(base_pr), "draws": draws},
            "others": rows}
