"""The one local-feature interface used by data preparation, matching, the app and evaluation."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # for annotations only: the functions import torch where they use it, as the rest of this module
    import torch


def require_descriptor_dim(dim, expected, source: str, consumer: str, hint: str = "") -> None:
    """The one descriptor-size check: ValueError "SOURCE gives D-d descriptors but CONSUMER takes E-d" (one line)
    unless they agree; None on either side means "any"."""
    if dim is not None and expected is not None and int(dim) != int(expected):
        raise ValueError(f"{source} gives {int(dim)}-d descriptors but {consumer} takes {int(expected)}-d{hint}")


SHAPE_FIELDS = ("scales", "oris")  # the optional per-keypoint fields of `Features` (SIFT's size and orientation)
PAD_SCALE = 6.0  # px: the size at which `describe` computes descriptors of points it was given (SIFT)


@dataclass
class Features:
    """Local features of one image, in pixels of the image they were extracted from.

    keypoints [K, 2] float32 (x, y) · scores [K] float32 in [0, 1] · descriptors [K, D] float32
    image_size (W, H) · scales [K] float32, the keypoint's size in pixels (OpenCV's `KeyPoint.size`), and
    oris [K] float32, its orientation in radians in [0, 2 pi): both only for detectors that have them (SIFT), else None.
    """

    keypoints: np.ndarray
    scores: np.ndarray
    descriptors: np.ndarray
    image_size: tuple[int, int]
    scales: np.ndarray | None = None
    oris: np.ndarray | None = None

    @property
    def has_scale_ori(self) -> bool:
        return self.scales is not None and self.oris is not None

    def __len__(self) -> int:
        return len(self.keypoints)

    @staticmethod
    def empty(descriptor_dim: int, image_size: tuple[int, int]) -> "Features":
        return Features(np.zeros((0, 2), np.float32), np.zeros(0, np.float32),
                        np.zeros((0, descriptor_dim), np.float32), image_size)

    @staticmethod
    def from_tensors(keypoints, scores, descriptors, image_size: tuple[int, int]) -> "Features":
        """From torch tensors (any device or dtype) to float32 numpy."""
        as_np = lambda t: t.detach().float().cpu().numpy().astype(np.float32)  # noqa: E731
        return Features(as_np(keypoints), as_np(scores), as_np(descriptors), image_size)

    def select(self, index: np.ndarray) -> "Features":
        """The features of the keypoints `index` (indices or a boolean mask), in that order."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return Features(self.keypoints[index], self.scores[index], self.descriptors[index], self.image_size,
                        pick(self.scales), pick(self.oris))

    def scaled(self, sx: float, sy: float, image_size: tuple[int, int]) -> "Features":
        """The same features with keypoints mapped to another resolution (e.g. back to the original image).
        Pixel centres sit at integer coordinates (OpenCV, hloc), hence the half-pixel shift."""
        kpts = (self.keypoints + 0.5) * np.array([sx, sy], dtype=np.float32) - 0.5
        scales = None if self.scales is None else (self.scales * np.float32(np.sqrt(sx * sy))).astype(np.float32)
        return Features(kpts.astype(np.float32), self.scores, self.descriptors, image_size, scales, self.oris)


class Extractor:
    """Base class: `extract(gray_uint8_image) -> Features`; `pad` fills up to K keypoints."""

    name = "base"
    descriptor_dim = 0
    # Long side (px) that images larger than it are downscaled to before extraction unless the caller says
    # otherwise (hloc's `resize_max` for these features: 1600 for SIFT; the networks below set 1024).
    matching_long_side = 1600

    def extract(self, image: np.ndarray, pad_to: int | None = None, rng: np.random.Generator | None = None) -> Features:
        raise NotImplementedError

    def describe(self, image: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """Descriptors [K, D] computed at given keypoints (used for random padding keypoints)."""
        raise NotImplementedError

    def padded(self, image: np.ndarray, feats: Features, pad_to: int | None, rng: np.random.Generator | None) -> Features:
        """`feats` padded to `pad_to` keypoints (when given), with `rng` or a fixed seed."""
        return self.pad(image, feats, pad_to, rng or np.random.default_rng(0)) if pad_to else feats

    def pad(self, image: np.ndarray, feats: Features, target: int, rng: np.random.Generator) -> Features:
        """Pad to `target` keypoints with random locations (score 0) described at those points, so batches stack."""
        missing = target - len(feats)
        if missing <= 0:
            return feats
        h, w = image.shape[:2]
        margin = 8.0 if min(h, w) > 32 else 0.0
        rand = rng.uniform([margin, margin], [max(w - margin, margin + 1e-3), max(h - margin, margin + 1e-3)],
                           size=(missing, 2)).astype(np.float32)
        desc = self.describe(image, rand)
        shape = {}
        if feats.has_scale_ori:  # what `describe` gives the random points: SIFT's size 6 px, angle 0
            shape = {"scales": np.concatenate([feats.scales, np.full(missing, PAD_SCALE, np.float32)]),
                     "oris": np.concatenate([feats.oris, np.zeros(missing, np.float32)])}
        return Features(
            np.concatenate([feats.keypoints, rand]).astype(np.float32),
            np.concatenate([feats.scores, np.zeros(missing, np.float32)]),
            np.concatenate([feats.descriptors, desc]).astype(np.float32),
            feats.image_size, **shape,
        )



class NetworkExtractor(Extractor):
    """A learned extractor (SuperPoint, ALIKED, XFeat): `extract` answers no keypoints for images smaller than
    `min_side` pixels and otherwise runs the network's `_detect(gray)` (-> Features in pixels of `gray`);
    `describe` answers zeros for no keypoints or small images and otherwise samples the network's dense map in
    `_describe(gray, keypoints)` (keypoints [K, 2] float32 on `self.device` -> descriptors [K, D] tensor)."""

    min_side = 32
    # hloc's and LightGlue's size for learned features; on 1600x1200 rendered scenes SAM-ALIKED's pose AUC@10 is
    # higher at 1024 than at the original size or 640 (README "Image size"), at 2.4x less extraction time.
    matching_long_side = 1024

    def extract(self, image: np.ndarray, pad_to: int | None = None, rng: np.random.Generator | None = None) -> Features:
        import torch

        gray = to_gray(image)
        h, w = gray.shape
        feats = None
        if min(h, w) >= self.min_side:
            with torch.inference_mode():
                feats = self._detect(gray)
        if feats is None:
            feats = Features.empty(self.descriptor_dim, (w, h))
        return self.padded(gray, feats, pad_to, rng)

    def _detect(self, gray: np.ndarray) -> Features | None:
        raise NotImplementedError

    def describe(self, image: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        import torch

        gray = to_gray(image)
        if len(keypoints) == 0 or min(gray.shape) < self.min_side:
            return np.zeros((len(keypoints), self.descriptor_dim), np.float32)
        with torch.inference_mode():
            kpts = torch.as_tensor(np.asarray(keypoints, np.float32), device=self.device)
            return self._describe(gray, kpts).float().cpu().numpy().astype(np.float32)

    def _describe(self, gray: np.ndarray, keypoints):
        raise NotImplementedError

def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 grayscale view of a gray, BGR or BGRA image."""
    import cv2

    if image.ndim == 2:
        gray = image
    elif image.shape[2] == 4:
        gray = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    else:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:
        gray = np.clip(gray, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(gray)


def extract_at_long_side(extractor: Extractor, gray: np.ndarray, long_side: int, upsample: bool | None = None) -> Features:
    """Features of uint8 `gray` [H, W] extracted at long side `long_side`, keypoints in the pixels of `gray`: what
    `samcli match` does. Larger images are downscaled; an extractor that resizes itself (`extract_for_matching`,
    ALIKED's reference pipeline) also brings smaller ones up when `upsample` (default: its own setting)."""
    if hasattr(extractor, "extract_for_matching"):
        return extractor.extract_for_matching(gray, long_side, upsample)
    from ..io.images import resize_long_side

    small, scale = resize_long_side(gray, long_side)
    feats = extractor.extract(small)
    return feats if scale == 1.0 else feats.scaled(1 / scale, 1 / scale, (gray.shape[1], gray.shape[0]))


class AsMatched:
    """`extractor` whose `extract(image, pad_to, rng)` gives the features `samcli match` extracts by default (long
    side `matching_long_side`; ALIKED: 1024 px, smaller images upsampled), so training pairs see the keypoints the
    matcher meets at run time. Every other attribute is the wrapped extractor's."""

    def __init__(self, extractor: Extractor):
        self.inner = extractor

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def extract(self, image: np.ndarray, pad_to: int | None = None, rng: np.random.Generator | None = None) -> Features:
        gray = to_gray(image)
        feats = extract_at_long_side(self.inner, gray, self.inner.matching_long_side)
        return self.inner.padded(gray, feats, pad_to, rng)


def image_key(gray: np.ndarray) -> tuple:
    """A cache key of an image's content: the dense maps of the last image are reused by `describe`."""
    import hashlib

    return gray.shape, hashlib.blake2b(gray.tobytes(), digest_size=16).digest()


def pair_shape_arrays(f0: Features, f1: Features) -> dict:
    """scales0/1 and oris0/1 of a pair's features, as pair files and training items store them, where both images
    have them (SIFT); else {}."""
    if not (f0.has_scale_ori and f1.has_scale_ori):
        return {}
    return {f"{k}{i}": getattr(f, k) for k in SHAPE_FIELDS for i, f in enumerate((f0, f1))}


def batch_input(feats: list[Features], device="cpu", mask: bool = True) -> dict:
    """One image side of the matcher input for B images, zero-padded to the largest count M: keypoints [B, M, 2],
    descriptors [B, M, D], scores [B, M], image_size [B, 2] (W, H), float32 tensors on `device`; mask [B, M] (True =
    real) unless `mask` is False; scales / oris [B, M] when every image has them (padding: PAD_SCALE, 0)."""
    import torch

    B, M, D = len(feats), max(len(f) for f in feats), feats[0].descriptors.shape[1]
    arrays = {"keypoints": np.zeros((B, M, 2), np.float32), "descriptors": np.zeros((B, M, D), np.float32),
              "scores": np.zeros((B, M), np.float32)}
    with_shape = all(f.has_scale_ori for f in feats)
    if with_shape:
        arrays["scales"], arrays["oris"] = np.full((B, M), PAD_SCALE, np.float32), np.zeros((B, M), np.float32)
    real = np.zeros((B, M), bool)
    for b, f in enumerate(feats):
        n = len(f)
        arrays["keypoints"][b, :n], arrays["descriptors"][b, :n], arrays["scores"][b, :n] = \
            f.keypoints, f.descriptors, f.scores
        real[b, :n] = True
        if with_shape:
            arrays["scales"][b, :n], arrays["oris"][b, :n] = f.scales, f.oris
    arrays["image_size"] = np.array([f.image_size for f in feats], np.float32).reshape(B, 2)
    if mask:
        arrays["mask"] = real
    return {k: torch.from_numpy(v).to(device) for k, v in arrays.items()}


def pair_input(f0: Features, f1: Features, device="cpu") -> dict:
    """The matcher input {"image0", "image1"} of one pair: `batch_input` of B = 1 without a mask (nothing is padded)."""
    return {"image0": batch_input([f0], device, mask=False), "image1": batch_input([f1], device, mask=False)}


def simple_nms(scores: torch.Tensor, radius: int) -> torch.Tensor:
    """Non-maximum suppression in a (2r+1)^2 window, the max-pool version of SuperGlue and of the reference ALIKED
    (the same code in both): the maxima of their window, ties included, plus two rounds of the maxima of what is
    left once the windows of those kept are zeroed. scores [B, H, W] or [B, 1, H, W] -> same, the rest set to 0."""
    import torch
    import torch.nn.functional as F

    if radius <= 0:
        return scores

    def max_pool(x):
        return F.max_pool2d(x, kernel_size=2 * radius + 1, stride=1, padding=radius)

    zeros = torch.zeros_like(scores)
    max_mask = scores == max_pool(scores)
    for _ in range(2):
        supp_mask = max_pool(max_mask.float()) > 0
        supp_scores = torch.where(supp_mask, zeros, scores)
        new_max_mask = supp_scores == max_pool(supp_scores)
        max_mask = max_mask | (new_max_mask & ~supp_mask)
    return torch.where(max_mask, scores, zeros)
