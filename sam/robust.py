"""Robust model fitting from point correspondences: one function per model, with the settings of each protocol
as a named preset, so `samcli match`, the evaluations and the app never carry their own RANSAC calls.

Presets (OpenCV estimator, iterations, confidence):
- "magsac++": what `samcli match`, `match-pairs` users and the app get (USAC MAGSAC++, 10,000, 0.9999);
- "ransac": the evaluation protocol of the paper's tables (SuperGlue's: OpenCV RANSAC, 2,000, 0.999);
- "usac", "lmeds": the evaluation protocol with another estimator (`eval homography` options).
Each call seeds OpenCV's RNG, so a result depends only on its inputs (re-scoring is reproducible).
"""
from __future__ import annotations

import cv2
import numpy as np

PRESETS = {
    "magsac++": (cv2.USAC_MAGSAC, 10000, 0.9999),
    "ransac": (cv2.RANSAC, 2000, 0.999),
    "usac": (cv2.USAC_MAGSAC, 2000, 0.999),
    "lmeds": (cv2.LMEDS, 2000, 0.999),
}


def _preset(name: str):
    if name not in PRESETS:
        raise ValueError(f"unknown robust estimator '{name}': choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def find_homography(p0: np.ndarray, p1: np.ndarray, threshold: float, preset: str = "magsac++"):
    """(H [3, 3] mapping p0 to p1, inlier mask [N]) from [N, 2] points; (None, all False) below 4 points or on
    failure."""
    flag, iters, confidence = _preset(preset)
    if len(p0) < 4:
        return None, np.zeros(len(p0), bool)
    cv2.setRNGSeed(0)
    H, mask = cv2.findHomography(np.asarray(p0, np.float64), np.asarray(p1, np.float64), flag, threshold,
                                 maxIters=iters, confidence=confidence)
    if H is None or mask is None:
        return None, np.zeros(len(p0), bool)
    return H, mask.ravel().astype(bool)


def find_fundamental(p0: np.ndarray, p1: np.ndarray, threshold: float, preset: str = "magsac++"):
    """(F [3, 3], inlier mask [N]) from [N, 2] points; (None, all False) below 8 points or on failure."""
    flag, iters, confidence = _preset(preset)
    if len(p0) < 8:
        return None, np.zeros(len(p0), bool)
    cv2.setRNGSeed(0)
    F, mask = cv2.findFundamentalMat(np.asarray(p0, np.float64), np.asarray(p1, np.float64), flag, threshold,
                                     confidence, iters)
    if F is None or mask is None:
        return None, np.zeros(len(p0), bool)
    return F[:3], mask.ravel().astype(bool)
