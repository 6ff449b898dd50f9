"""Reading images safely: one clear error for anything that is not a usable picture."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXTENSIONS = {".jpg", ".jpeg", ".png", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp"}
MAX_PIXELS = 64_000_000  # refuse decompression bombs before decoding


class ImageError(ValueError):
    """An input that is not a readable image."""


def list_images(folders) -> list[Path]:
    """All image files below the given folders, sorted; a clear error when a folder is missing or empty."""
    out = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise ImageError(f"image folder not found: {folder}")
        out += [p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()]
    if not out:
        raise ImageError(f"no images found in {', '.join(map(str, folders))}")
    return sorted(set(out))


def read_image(path, grayscale: bool = True) -> np.ndarray:
    """uint8 image (gray or BGR). Raises ImageError for missing, corrupt or non-image files."""
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"image not found: {path}")
    if os.path.getsize(path) == 0:
        raise ImageError(f"empty file: {path}")
    data = np.fromfile(str(path), dtype=np.uint8)
    flag = cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_COLOR
    try:
        img = cv2.imdecode(data, flag)
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        raise ImageError(f"not a readable image: {path}")
    if img.shape[0] * img.shape[1] > MAX_PIXELS:
        raise ImageError(f"image too large ({img.shape[1]}x{img.shape[0]}): {path}")
    return img


def resize_long_side(img: np.ndarray, long_side: int | None) -> tuple[np.ndarray, float]:
    """Downscale so that max(H, W) <= long_side; returns (image, scale) with scale = new / old."""
    h, w = img.shape[:2]
    if not long_side or max(h, w) <= long_side:
        return img, 1.0
    scale = long_side / max(h, w)
    new = cv2.resize(img, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    return new, scale
