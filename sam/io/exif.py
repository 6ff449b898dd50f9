"""EXIF orientation: the two pixel frames of a photo whose file says "display me rotated" (tag 0x0112, as phones
store portrait shots).

- upright: the image as a viewer shows it (the tag applied). Features are extracted here, since ALIKED, XFeat and
  SuperPoint are not invariant to 90° turns and the matchers were trained on upright pairs; `samcli match` and the
  app report and draw in this frame.
- stored: the pixels as the file holds them. COLMAP ignores the tag (colmap/colmap#1406: the same camera keeps one
  set of intrinsics), so features.h5 holds keypoints, image_size and SIFT orientations in this frame
  (and `exif_orientation`), and a COLMAP database built from it agrees with the images COLMAP reads.

The tag is read with Pillow (header only); images are decoded with OpenCV told to ignore the tag and turned here,
so the decoded pixels and the keypoint mapping come from the same 8 transforms. Pixel centres are at integers.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

EXIF_ORIENTATION_TAG = 0x0112
ORIENTATIONS = range(1, 9)
# upright = A @ stored + t: the linear part A of each orientation (t follows from the image size, `_affine`)
_LINEAR = {1: ((1, 0), (0, 1)), 2: ((-1, 0), (0, 1)), 3: ((-1, 0), (0, -1)), 4: ((1, 0), (0, -1)),
           5: ((0, 1), (1, 0)), 6: ((0, -1), (1, 0)), 7: ((0, -1), (-1, 0)), 8: ((0, 1), (-1, 0))}


def read_orientation(path) -> int:
    """The EXIF orientation (1-8) of an image file; 1 when it has none, an invalid one, or Pillow cannot parse it
    (the decoder decides about the file itself)."""
    import warnings

    import PIL.Image

    try:
        with warnings.catch_warnings():  # only the header is read: Pillow's decompression-bomb warning does not apply
            warnings.simplefilter("ignore", PIL.Image.DecompressionBombWarning)
            with PIL.Image.open(Path(path)) as im:
                value = int(im.getexif().get(EXIF_ORIENTATION_TAG, 1))
    except Exception:  # noqa: BLE001 - any unreadable header means "no orientation"; decoding reports the file
        return 1  # (also an image over twice Pillow's pixel limit, ~179 Mpx: it is matched as stored)
    return value if value in ORIENTATIONS else 1


def swaps_axes(orientation: int) -> bool:
    """Whether the upright image is the stored one transposed (width and height exchanged)."""
    return orientation in (5, 6, 7, 8)


def upright_size(stored_size: tuple[int, int], orientation: int) -> tuple[int, int]:
    w, h = stored_size
    return (h, w) if swaps_axes(orientation) else (w, h)


def stored_size(upright: tuple[int, int], orientation: int) -> tuple[int, int]:
    return upright_size(upright, orientation)  # exchanging twice is the identity


def upright_image(img: np.ndarray, orientation: int) -> np.ndarray:
    """The stored pixels [H, W(, C)] turned as a viewer shows them."""
    ops = {1: lambda a: a, 2: lambda a: cv2.flip(a, 1), 3: lambda a: cv2.rotate(a, cv2.ROTATE_180),
           4: lambda a: cv2.flip(a, 0), 5: cv2.transpose, 6: lambda a: cv2.rotate(a, cv2.ROTATE_90_CLOCKWISE),
           7: lambda a: cv2.rotate(cv2.transpose(a), cv2.ROTATE_180),
           8: lambda a: cv2.rotate(a, cv2.ROTATE_90_COUNTERCLOCKWISE)}
    return np.ascontiguousarray(ops[orientation](img))


def _affine(orientation: int, stored: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(A [2, 2], t [2]) with upright = A @ stored + t for points of an image of stored size (W, H)."""
    A = np.asarray(_LINEAR[orientation], np.float64)
    w, h = stored
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64) @ A.T
    return A, -corners.min(axis=0)  # the turned image starts at (0, 0)


def to_upright(points: np.ndarray, orientation: int, stored: tuple[int, int]) -> np.ndarray:
    """Points [N, 2] (x, y) in stored pixels -> upright pixels; `stored` is the stored (W, H)."""
    if orientation == 1:
        return points
    A, t = _affine(orientation, stored)
    return (np.asarray(points, np.float64) @ A.T + t).astype(np.asarray(points).dtype)


def to_stored(points: np.ndarray, orientation: int, stored: tuple[int, int]) -> np.ndarray:
    """Points [N, 2] in upright pixels -> stored pixels (the inverse of `to_upright`; A is orthogonal)."""
    if orientation == 1:
        return points
    A, t = _affine(orientation, stored)
    return ((np.asarray(points, np.float64) - t) @ A).astype(np.asarray(points).dtype)


def angles_to_upright(angles: np.ndarray, orientation: int) -> np.ndarray:
    """Keypoint orientations (radians, of the direction (cos a, sin a) in x-right / y-down pixels) turned with
    the image, in [0, 2π)."""
    return _turn_angles(angles, np.asarray(_LINEAR[orientation], np.float64))


def angles_to_stored(angles: np.ndarray, orientation: int) -> np.ndarray:
    return _turn_angles(angles, np.asarray(_LINEAR[orientation], np.float64).T)


def _turn_angles(angles: np.ndarray, A: np.ndarray) -> np.ndarray:
    a = np.asarray(angles, np.float64)
    d = np.stack([np.cos(a), np.sin(a)], -1) @ A.T
    return (np.arctan2(d[..., 1], d[..., 0]) % (2 * np.pi)).astype(np.asarray(angles).dtype)
