"""OpenCV SIFT / RootSIFT: no weights needed, the default features under SAM."""
from __future__ import annotations

import cv2
import numpy as np

from .base import PAD_SCALE, Extractor, Features, to_gray


def _fill_empty(desc: np.ndarray) -> np.ndarray:
    """A point in a flat region has an all-zero SIFT vector: make it uniform so every descriptor is unit-norm."""
    empty = np.abs(desc).sum(axis=1) < 1e-6
    if empty.any():
        desc = desc.copy()
        desc[empty] = 1.0
    return desc


def root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman): L1-normalise, square root -> unit L2 norm."""
    desc = _fill_empty(desc)
    desc = desc / (np.abs(desc).sum(axis=1, keepdims=True) + 1e-8)
    return np.sqrt(np.maximum(desc, 0)).astype(np.float32)


def l2_normalise(desc: np.ndarray) -> np.ndarray:
    desc = _fill_empty(desc)
    return (desc / (np.linalg.norm(desc, axis=1, keepdims=True) + 1e-8)).astype(np.float32)


class SIFT(Extractor):
    """Top-K SIFT keypoints by response, scores normalised to [0, 1] by the strongest response."""

    descriptor_dim = 128

    def __init__(self, max_keypoints: int = 512, root: bool = True, contrast_threshold: float = 0.02):
        self.max_keypoints = int(max_keypoints)
        self.root = root
        self.name = "rootsift" if root else "sift"
        # A low contrast threshold so that textured photos reach K keypoints; top-K by response below.
        self._sift = cv2.SIFT_create(contrastThreshold=contrast_threshold)

    def _normalise(self, desc: np.ndarray) -> np.ndarray:
        return root_sift(desc) if self.root else l2_normalise(desc)

    def extract(self, image, pad_to=None, rng=None) -> Features:
        gray = to_gray(image)
        h, w = gray.shape
        kps = self._sift.detect(gray, None) if min(h, w) >= 16 else []
        kps = sorted(kps, key=lambda k: -k.response)[: self.max_keypoints]
        if kps:
            kps, desc = self._sift.compute(gray, kps)
        if not kps or desc is None:
            feats = Features(np.zeros((0, 2), np.float32), np.zeros(0, np.float32),
                             np.zeros((0, self.descriptor_dim), np.float32), (w, h),
                             np.zeros(0, np.float32), np.zeros(0, np.float32))
        else:
            kpts = np.array([k.pt for k in kps], dtype=np.float32)
            resp = np.array([k.response for k in kps], dtype=np.float32)
            scores = resp / max(float(resp.max()), 1e-8)
            scales = np.array([k.size for k in kps], dtype=np.float32)
            oris = np.deg2rad(np.array([k.angle for k in kps], dtype=np.float64) % 360.0).astype(np.float32)
            feats = Features(kpts, scores, self._normalise(desc.astype(np.float32)), (w, h), scales, oris)
        if pad_to:
            feats = self.pad(gray, feats, pad_to, rng or np.random.default_rng(0))
        return feats

    def describe(self, image, keypoints):
        gray = to_gray(image)
        if len(keypoints) == 0:
            return np.zeros((0, self.descriptor_dim), np.float32)
        kps = [cv2.KeyPoint(float(x), float(y), PAD_SCALE) for x, y in keypoints]
        kps_out, desc = self._sift.compute(gray, kps)
        if desc is None or len(kps_out) != len(kps):
            # OpenCV drops points too close to the border: describe those as zeros (normalised to uniform).
            out = np.zeros((len(kps), 128), np.float32)
            if desc is not None:
                lookup = {(round(k.pt[0], 3), round(k.pt[1], 3)): d for k, d in zip(kps_out, desc)}
                for i, (x, y) in enumerate(keypoints):
                    out[i] = lookup.get((round(float(x), 3), round(float(y), 3)), np.ones(128, np.float32))
            desc = out
        return self._normalise(desc.astype(np.float32))
