"""Self-supervised homography pairs: corner-perturbation sampler, photometric augmentation, ground truth.

A pair is two 640x480 views of one photo: view 0 an axis-aligned crop, view 1 a perturbed quadrilateral
(scale, rotation, perspective, translation) rectified to the same size. H_0to1 maps view-0 pixels to view 1.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from ..features.base import pair_shape_arrays
from ..geometry import homography_ground_truth


@dataclass
class HomographyConfig:
    """Sampler and augmentation options. Every draw is uniform within the bounds given."""

    size: tuple[int, int] = (640, 480)          # output (W, H)
    difficulty: float = 0.7                     # perspective: corners move up to difficulty * 0.25 * side
    max_angle: float = 45.0                     # rotation, degrees, +-
    scale: tuple[float, float] = (0.7, 1.4)     # zoom of view 1 relative to view 0 (log-uniform)
    translation: float = 0.2                    # shift of view 1's centre, fraction of the crop size
    crop_zoom: tuple[float, float] = (0.6, 1.0) # view-0 crop size relative to the largest that fits
    photometric: float = 0.5                    # strength of photometric change in [0, 1]
    positive_px: float = 3.0
    negative_px: float = 5.0

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "HomographyConfig":
        """Inverse of to_dict, also for its JSON form (the `sampler` attribute of a pair file: lists for tuples)."""
        d = dict(d)
        for key in ("size", "scale", "crop_zoom"):
            d[key] = tuple(d[key])
        return HomographyConfig(**d)


PRESETS = {
    "moderate": HomographyConfig(difficulty=0.5, max_angle=30.0, scale=(0.75, 1.33), photometric=0.4),
    "train": HomographyConfig(difficulty=0.8, max_angle=60.0, scale=(0.55, 1.8), photometric=0.7),
    "hard": HomographyConfig(difficulty=0.8, max_angle=60.0, scale=(0.55, 1.8), photometric=1.0),
}


def _rect(cx, cy, w, h):
    return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                     [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]], dtype=np.float64)


def sample_quads(image_wh: tuple[int, int], cfg: HomographyConfig, rng: np.random.Generator):
    """Two quadrilaterals in the source photo: an axis-aligned crop (view 0) and its perturbation (view 1)."""
    W, H = image_wh
    out_w, out_h = cfg.size
    aspect = out_w / out_h
    fit_w = min(W, H * aspect)
    zoom = rng.uniform(*cfg.crop_zoom)
    cw, ch = fit_w * zoom, fit_w * zoom / aspect
    cx = rng.uniform(cw / 2, W - cw / 2)
    cy = rng.uniform(ch / 2, H - ch / 2)
    quad0 = _rect(cx, cy, cw, ch)
    for attempt in range(30):
        shrink = 0.9 ** attempt  # fall back towards milder warps if the quad leaves the photo
        s = np.exp(rng.uniform(np.log(cfg.scale[0]), np.log(cfg.scale[1])))
        angle = np.deg2rad(rng.uniform(-cfg.max_angle, cfg.max_angle)) * shrink
        # View 1 shows a region 1/s the size (zoom in for s > 1).
        base = _rect(0, 0, cw / s, ch / s)
        jitter = rng.uniform(-1, 1, size=(4, 2)) * cfg.difficulty * 0.25 * np.array([cw / s, ch / s]) * shrink
        quad = base + jitter
        c, si = np.cos(angle), np.sin(angle)
        quad = quad @ np.array([[c, -si], [si, c]]).T
        t = rng.uniform(-1, 1, size=2) * cfg.translation * np.array([cw, ch]) * shrink
        quad = quad + np.array([cx, cy]) + t
        inside = (quad[:, 0] >= 0).all() and (quad[:, 0] <= W).all() and (quad[:, 1] >= 0).all() and (quad[:, 1] <= H).all()
        if inside and cv2.isContourConvex(quad.astype(np.float32)):
            return quad0, quad
    # The photo is too small for this warp: a shifted copy of view 0 keeps the pair valid.
    return quad0, quad0.copy()


def sample_pair_geometry(image_wh, cfg: HomographyConfig, rng: np.random.Generator):
    """(H_src_to_0, H_src_to_1, H_0to1) for one pair."""
    out_w, out_h = cfg.size
    target = np.array([[0, 0], [out_w, 0], [out_w, out_h], [0, out_h]], dtype=np.float32)
    quad0, quad1 = sample_quads(image_wh, cfg, rng)
    H0 = cv2.getPerspectiveTransform(quad0.astype(np.float32), target).astype(np.float64)
    H1 = cv2.getPerspectiveTransform(quad1.astype(np.float32), target).astype(np.float64)
    H_0to1 = H1 @ np.linalg.inv(H0)
    return H0, H1, H_0to1 / H_0to1[2, 2]


def photometric_augment(img: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """Brightness/contrast/gamma, Gaussian blur, motion blur, noise, JPEG — each drawn with `strength`."""
    if strength <= 0:
        return img
    x = img.astype(np.float32) / 255.0
    if rng.random() < 0.8:
        x = x * rng.uniform(1 - 0.5 * strength, 1 + 0.5 * strength) + rng.uniform(-0.25, 0.25) * strength
        x = np.clip(x, 0, 1) ** np.exp(rng.uniform(-0.7, 0.7) * strength)
    if rng.random() < 0.3 * strength:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.5, 0.5 + 1.5 * strength))
    if rng.random() < 0.3 * strength:
        k = int(rng.integers(3, 3 + int(8 * strength) + 1)) | 1
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2] = 1.0 / k
        rot = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), rng.uniform(0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (k, k))
        x = cv2.filter2D(x, -1, kernel / max(kernel.sum(), 1e-6))
    if rng.random() < 0.5 * strength:
        x = x + rng.normal(0, rng.uniform(0.005, 0.04 * strength + 0.005), x.shape).astype(np.float32)
    out = np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.4 * strength:
        quality = int(rng.integers(max(10, int(90 - 70 * strength)), 95))
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


def make_pair(photo_gray: np.ndarray, cfg: HomographyConfig, extractor, num_keypoints: int, rng: np.random.Generator):
    """One training pair from a grayscale photo: images, features, H_0to1 and ground truth."""
    H0, H1, H_0to1 = sample_pair_geometry((photo_gray.shape[1], photo_gray.shape[0]), cfg, rng)
    img0 = cv2.warpPerspective(photo_gray, H0, cfg.size, flags=cv2.INTER_LINEAR)
    img1 = cv2.warpPerspective(photo_gray, H1, cfg.size, flags=cv2.INTER_LINEAR)
    img0 = photometric_augment(img0, cfg.photometric * 0.3, rng)
    img1 = photometric_augment(img1, cfg.photometric, rng)
    f0 = extractor.extract(img0, pad_to=num_keypoints, rng=rng)
    f1 = extractor.extract(img1, pad_to=num_keypoints, rng=rng)
    gt0, gt1 = homography_ground_truth(f0.keypoints, f1.keypoints, H_0to1, cfg.positive_px, cfg.negative_px)
    return {
        "image0": img0, "image1": img1, "H_0to1": H_0to1.astype(np.float64), "H_src0": H0, "H_src1": H1,
        "keypoints0": f0.keypoints, "keypoints1": f1.keypoints,
        "scores0": f0.scores, "scores1": f1.scores,
        "descriptors0": f0.descriptors, "descriptors1": f1.descriptors,
        "gt_matches0": gt0, "gt_matches1": gt1,
        **pair_shape_arrays(f0, f1),
    }


