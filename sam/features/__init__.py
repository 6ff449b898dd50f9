"""Local features: one `Extractor` interface, built by name."""
from __future__ import annotations

from .base import Extractor, Features, to_gray
from .sift import SIFT

FEATURE_NAMES = ("rootsift", "sift", "superpoint")


def build_extractor(name: str = "rootsift", max_keypoints: int = 512, superpoint_weights: str | None = None) -> Extractor:
    """The extractor called `name`; SuperPoint needs its weights from a user path (never downloaded)."""
    if name in ("rootsift", "sift"):
        return SIFT(max_keypoints=max_keypoints, root=(name == "rootsift"))
    if name == "superpoint":
        from .superpoint import SuperPointExtractor

        if not superpoint_weights:
            raise ValueError("SuperPoint needs --superpoint-weights PATH (the MagicLeap superpoint_v1.pth state dict)")
        return SuperPointExtractor(superpoint_weights, max_keypoints=max_keypoints)
    raise ValueError(f"unknown features '{name}': choose one of {', '.join(FEATURE_NAMES)}")


__all__ = ["Extractor", "Features", "SIFT", "build_extractor", "to_gray", "FEATURE_NAMES"]
