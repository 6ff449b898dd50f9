"""Reading images safely: one clear error for anything that is not a usable picture.

Size limits: an image whose header announces more than MAX_PIXELS is refused before decoding (a likely
decompression bomb). `decode_image(path, max_pixels=N)` decodes images over N pixels at 1/2, 1/4 or 1/8
of their size (OpenCV's IMREAD_REDUCED_*, native DCT scaling for JPEG) and returns their original size,
so that callers can report keypoints in original pixels; `read_image` always decodes at full size.
The native decoders' complaints (libpng, libjpeg, libtiff print to the process's stderr) are captured
and become part of the one-line error instead of extra lines on the terminal.
"""
from __future__ import annotations

import contextlib
import os
import re
import struct
import sys
import tempfile
import threading
from pathlib import Path

import cv2
import numpy as np

from .exif import read_orientation, upright_image, upright_size

IMAGE_EXTENSIONS = {".jpg", ".jpeg", ".png", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp"}
MAX_PIXELS = 256_000_000     # refused before decoding: e.g. 16000x16000 (decompression bombs are far larger)
REDUCE_PIXELS = 64_000_000   # decode_image's default: larger images are decoded at reduced size
_REDUCED = {1: (cv2.IMREAD_GRAYSCALE, cv2.IMREAD_COLOR),
            2: (cv2.IMREAD_REDUCED_GRAYSCALE_2, cv2.IMREAD_REDUCED_COLOR_2),
            4: (cv2.IMREAD_REDUCED_GRAYSCALE_4, cv2.IMREAD_REDUCED_COLOR_4),
            8: (cv2.IMREAD_REDUCED_GRAYSCALE_8, cv2.IMREAD_REDUCED_COLOR_8)}
_STDERR_LOCK = threading.Lock()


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


def header_size(data: bytes) -> tuple[int, int] | None:
    """(W, H) announced by a PNG or JPEG header, read without decoding; None for other formats or a
    header that cannot be parsed (the decoder then decides). JPEG sizes are before EXIF rotation."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if len(data) >= 24 and data[12:16] == b"IHDR":
            return struct.unpack(">II", data[16:24])
        return None
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            if i + 9 > len(data):
                return None
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            return None
        i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
    return None


@contextlib.contextmanager
def _native_stderr(messages: list):
    """Collect what native code writes to file descriptor 2 inside the block into `messages` (lines).
    Serialised by a lock; falls back to doing nothing where fd 2 cannot be duplicated."""
    with _STDERR_LOCK:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError, AttributeError):
            yield
            return
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                tmp.seek(0)
                text = tmp.read().decode("utf-8", "replace")
                messages += [line.strip() for line in text.splitlines() if line.strip()]


def _decoder_reason(messages: list[str]) -> str:
    """The decoder's own words, shortened, as ' (reason)': 'libpng error: X' -> 'X'; OpenCV log lines lose
    their prefix, error code and function name."""
    if not messages:
        return ""
    msg = messages[0]
    if msg.startswith("["):  # [ERROR:0@1.2] global file.cpp:123 function ...: reason
        msg = msg.rsplit(": ", 1)[-1]
    msg = re.sub(r"^\(-?\d+:[^)]*\)\s*", "", msg)
    msg = re.sub(r"\s+in function '.*'$", "", msg)
    msg = re.sub(r"^lib\w+ (error|warning):\s*", "", msg).strip(" :")
    return f" ({msg[:120]})" if msg else ""


def _original_size(header: tuple[int, int] | None, decoded: np.ndarray, factor: int) -> tuple[int, int]:
    """(W, H) of the full-size stored image that `decoded` (its stored pixels, reduced by `factor`) comes from."""
    h, w = decoded.shape[:2]
    if factor == 1 or header is None:
        return w * factor, h * factor
    W, H = header
    fits = lambda a, b: abs(a / factor - b) <= 1
    if fits(W, w) and fits(H, h):
        return W, H
    return w * factor, h * factor


def _refuse_too_large(size: tuple[int, int], path) -> None:
    w, h = size
    if w * h > MAX_PIXELS:
        raise ImageError(f"image too large: {w}x{h} ({w * h / 1e6:.0f} Mpx, limit {MAX_PIXELS / 1e6:.0f} Mpx): {path}")


def decode_image(path, grayscale: bool = True, max_pixels: int | None = REDUCE_PIXELS) -> tuple[np.ndarray, tuple[int, int]]:
    """(uint8 image (gray or BGR), original (W, H)), upright: turned by its EXIF orientation as a viewer shows it
    (`decode_oriented` also gives the orientation). An image over `max_pixels` (by its header) is decoded at the
    smallest of 1/2, 1/4, 1/8 of its size that fits (None: always full size). Raises ImageError for missing,
    empty, corrupt, truncated or non-image files and for images over MAX_PIXELS."""
    img, size, _ = decode_oriented(path, grayscale, max_pixels)
    return img, size


def decode_oriented(path, grayscale: bool = True,
                    max_pixels: int | None = REDUCE_PIXELS) -> tuple[np.ndarray, tuple[int, int], int]:
    """`decode_image`'s (upright image, upright original (W, H)) and the file's EXIF orientation (1-8, sam.io.exif):
    the stored pixels are decoded with OpenCV told to ignore the tag, then turned by sam.io.exif, so the pixels
    and the keypoint mapping of sam.io.exif.to_stored agree by construction."""
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"image not found: {path}")
    if os.path.getsize(path) == 0:
        raise ImageError(f"empty file: {path}")
    data = np.fromfile(str(path), dtype=np.uint8)
    header = header_size(data[:1 << 16].tobytes())
    if header is not None:
        _refuse_too_large(header, path)
    factor = 1
    if header is not None and max_pixels:
        while factor < 8 and header[0] * header[1] / factor**2 > max_pixels:
            factor *= 2
    flag = _REDUCED[factor][0 if grayscale else 1] | cv2.IMREAD_IGNORE_ORIENTATION
    messages: list[str] = []
    with _native_stderr(messages):
        try:
            img = cv2.imdecode(data, flag)
        except cv2.error as e:
            messages.append(str(e).strip().splitlines()[-1] if str(e).strip() else "decoder error")
            img = None
    if img is None or img.size == 0:
        raise ImageError(f"not a readable image: {path}{_decoder_reason(messages)}")
    size = _original_size(header, img, factor)
    _refuse_too_large(size, path)  # formats whose header we do not parse
    orientation = read_orientation(path)
    return upright_image(img, orientation), upright_size(size, orientation), orientation


def read_image(path, grayscale: bool = True) -> np.ndarray:
    """uint8 image (gray or BGR) at full size. Raises ImageError for missing, corrupt or non-image files and
    images over MAX_PIXELS."""
    return decode_image(path, grayscale, max_pixels=None)[0]


def long_side_size(w: int, h: int, long_side: int | None) -> tuple[tuple[int, int], float]:
    """((W', H'), scale) that `resize_long_side` gives a w x h image: downscaled so that max(H', W') <= long_side."""
    if not long_side or max(h, w) <= long_side:
        return (w, h), 1.0
    scale = long_side / max(h, w)
    return (max(1, round(w * scale)), max(1, round(h * scale))), scale


def resize_long_side(img: np.ndarray, long_side: int | None) -> tuple[np.ndarray, float]:
    """Downscale so that max(H, W) <= long_side; returns (image, scale) with scale = new / old."""
    h, w = img.shape[:2]
    size, scale = long_side_size(w, h, long_side)
    if scale == 1.0:
        return img, 1.0
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA), scale
