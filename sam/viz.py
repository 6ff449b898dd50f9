"""Pictures of a MatchResult: matches side by side (inliers coloured by confidence, outliers red) and the
group view of the paper's Figures 1 and 6 (each keypoint coloured by its group in both images)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .defaults import DRAWN_MATCHES
from .matching import MatchResult

GROUP_COLORS = [(255, 200, 0), (60, 120, 255), (80, 220, 80), (200, 80, 220)]  # BGR: overlap cyan-ish, other orange
OUTLIER_COLOR = (40, 40, 230)
TEXT_COLOR = (255, 255, 255)


def _bgr(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img[..., :3].copy()


def _side_by_side(img0, img1, height: int, gap: int = 8):
    """Both images scaled to `height` next to each other; returns canvas and per-image (scale, x offset)."""
    placed, layout, x = [], [], 0
    for img in (img0, img1):
        s = height / img.shape[0]
        r = cv2.resize(_bgr(img), (max(1, round(img.shape[1] * s)), height), interpolation=cv2.INTER_AREA)
        placed.append(r)
        layout.append((s, x))
        x += r.shape[1] + gap
    canvas = np.full((height, x - gap, 3), 255, np.uint8)
    for r, (_, ox) in zip(placed, layout):
        canvas[:, ox:ox + r.shape[1]] = r
    return canvas, layout


def _keypoint_scales(result: MatchResult, height: int) -> tuple[float, float]:
    """Canvas px per keypoint px: keypoints are in original pixels, also when the images passed to the
    drawing were decoded at reduced size (sam.io.images.decode_image)."""
    return height / result.image_size0[1], height / result.image_size1[1]


def _confidence_color(c: float):
    """Low confidence yellow-ish to high confidence green (BGR)."""
    c = float(np.clip(c, 0, 1))
    return (int(40 + 60 * c), int(200 + 55 * c), int(255 * (1 - c)))


def _banner(canvas, text):
    bar = np.full((28, canvas.shape[1], 3), 30, np.uint8)
    cv2.putText(bar, text, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, TEXT_COLOR, 1, cv2.LINE_AA)
    return np.concatenate([bar, canvas], 0)


def drawn_matches(scores: np.ndarray, max_lines: int | None = DRAWN_MATCHES) -> np.ndarray:
    """Rows of a result's `pairs` to draw: the `max_lines` most confident (scores [n_matches]), all for None."""
    order = np.argsort(-scores, kind="stable")
    return order if max_lines is None else order[:max_lines]


def draw_matches(img0, img1, result: MatchResult, height: int = 480, max_lines: int | None = DRAWN_MATCHES) -> np.ndarray:
    """BGR picture: the `max_lines` most confident match lines (None: all), inliers coloured by confidence, RANSAC
    outliers in red; the banner counts every match."""
    canvas, ((_, x0), (_, x1)) = _side_by_side(img0, img1, height)
    s0, s1 = _keypoint_scales(result, height)
    pairs = result.pairs
    scores = result.matching_scores0[pairs[:, 0]] if len(pairs) else np.zeros(0)
    inl = result.inliers if result.inliers is not None and len(result.inliers) == len(pairs) else np.ones(len(pairs), bool)
    order = drawn_matches(scores, max_lines)
    for k in sorted(order, key=lambda k: inl[k]):  # inliers drawn on top
        p = result.keypoints0[pairs[k, 0]] * s0 + (x0, 0)
        q = result.keypoints1[pairs[k, 1]] * s1 + (x1, 0)
        color = _confidence_color(scores[k]) if inl[k] else OUTLIER_COLOR
        a, b = tuple(int(v) for v in np.round(p)), tuple(int(v) for v in np.round(q))
        cv2.line(canvas, a, b, color, 1, cv2.LINE_AA)
        cv2.circle(canvas, a, 2, color, -1, cv2.LINE_AA)
        cv2.circle(canvas, b, 2, color, -1, cv2.LINE_AA)
    n_in = int(inl.sum()) if result.inliers is not None else None
    text = f"SAM  {len(result.keypoints0)}/{len(result.keypoints1)} keypoints  {len(pairs)} matches"
    if n_in is not None:
        text += f"  {n_in} {result.ransac} inliers (coloured by confidence)  {len(pairs) - n_in} outliers (red)"
    if len(order) < len(pairs):
        text += f"  ({len(order)} most confident drawn)"
    return _banner(canvas, text)


def draw_groups(img0, img1, result: MatchResult, height: int = 480) -> np.ndarray:
    """BGR picture: every keypoint coloured by its group (0 = overlap), in both images."""
    canvas, layout = _side_by_side(img0, img1, height)
    layout = [(s, ox) for s, (_, ox) in zip(_keypoint_scales(result, height), layout)]
    dim = (canvas.astype(np.float32) * 0.6).astype(np.uint8)  # dimmed so the points stand out
    for kpts, groups, (s, ox) in ((result.keypoints0, result.groups0, layout[0]), (result.keypoints1, result.groups1, layout[1])):
        for (x, y), g in zip(kpts, groups):
            cv2.circle(dim, (int(round(x * s + ox)), int(round(y * s))), 3, GROUP_COLORS[int(g) % len(GROUP_COLORS)], -1, cv2.LINE_AA)
    n0 = [int((result.groups0 == g).sum()) for g in (0, 1)]
    n1 = [int((result.groups1 == g).sum()) for g in (0, 1)]
    return _banner(dim, f"groups  cyan: overlap ({n0[0]} | {n1[0]})   orange: non-overlap ({n0[1]} | {n1[1]})")


def draw_result(img0, img1, result: MatchResult, groups: bool = True, height: int = 480,
                max_lines: int | None = DRAWN_MATCHES) -> np.ndarray:
    """Matches on top (`max_lines` of them, None: all), groups below (same width)."""
    top = draw_matches(img0, img1, result, height, max_lines)
    if not groups:
        return top
    bottom = draw_groups(img0, img1, result, height)
    w = max(top.shape[1], bottom.shape[1])
    pad = lambda im: np.pad(im, ((0, 0), (0, w - im.shape[1]), (0, 0)), constant_values=255)
    return np.concatenate([pad(top), np.full((6, w, 3), 255, np.uint8), pad(bottom)], 0)


def _picture_extension(path) -> str:
    return Path(path).suffix.lower() or ".png"


def can_write_picture(path) -> bool:
    """Whether OpenCV can encode a picture for this file name (no suffix: PNG)."""
    return cv2.haveImageWriter("x" + _picture_extension(path))


def save_image(path, image: np.ndarray) -> None:
    """Write a picture atomically (format from the extension)."""
    from .io.atomic import write_bytes_atomic

    ext = _picture_extension(path)
    if not can_write_picture(path):
        raise ValueError(f"cannot write a picture as '{ext}': use .png or .jpg")
    ok, buf = cv2.imencode(ext, image)
    if not ok:
        raise ValueError(f"cannot write an image as '{ext}'")
    write_bytes_atomic(path, buf.tobytes())
