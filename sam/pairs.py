"""Which images to match: hloc pairs files made from a folder of photos (`samcli pairs`).

The image list is every image file below IMAGES (subfolders too), named by its path relative to IMAGES with '/'
separators, sorted: the names features.h5 and matches.h5 use (sam.io.hloc). Three modes, as hloc's
pairs_from_exhaustive / pairs_from_sequential / pairs_from_retrieval:

* exhaustive: every unordered pair once, (i, j) for i < j in list order: n (n - 1) / 2 pairs.
* sequential: capture order is the sorted list (video frames, or photos named by time: frame_000123.jpg).
  Each image i is paired with the next `window` images i + 1 .. i + window. Loop closure (`loop_closures` N > 0):
  every N-th image (i = 0, N, 2N, ...) is also paired with its `num_matched` most similar images by retrieval
  (below) among those outside its window (|i - j| > window), so that a walk returning to its start links up.
* retrieval: each image is paired with its `num_matched` most similar images (cosine similarity of global
  descriptors); pairs found from both sides are written once.

Retrieval's global descriptor is VLAD (Jégou et al., CVPR 2010) over RootSIFT (Arandjelović & Zisserman, CVPR
2012), with intra-normalisation and signed square roots ("All about VLAD", CVPR 2013), on a vocabulary of
`vocabulary` words learnt by OpenCV k-means (cv2.kmeans, k-means++ seeding, fixed seed) on the descriptors of the
image set itself. Why this one: it needs no downloaded weights (NetVLAD / DINOv2 would), OpenCV's SIFT and k-means
are well kept and deterministic, it runs on a CPU in well under a second per image, and it is independent of the
features being matched (SAM on ALIKED or SIFT, a peer), so the same pairs serve every matcher. Its limit is
that of a bag of local words: it finds overlapping views of textured scenes, not views across large appearance
changes; use exhaustive pairs where the image count allows (a few hundred images).

A pairs file has one `name0 name1` per line, pairs in list order (i < j), nothing else.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np

from .io.hloc import check_image_name
from .io.images import IMAGE_EXTENSIONS, ImageError

MODES = ("exhaustive", "sequential", "retrieval")
DEFAULT_WINDOW = 10          # hloc's pairs_from_sequential overlap
DEFAULT_NUM_MATCHED = 10
VOCABULARY = 32              # VLAD words: 32 x 128 = 4,096-d descriptors
RETRIEVAL_KEYPOINTS = 1024   # RootSIFT keypoints per image for the global descriptor
RETRIEVAL_LONG_SIDE = 640    # images are described at this long side (downscaled only)
KMEANS_SAMPLE = 100_000      # descriptors k-means is run on (a fixed-seed sample of all)

Progress = Callable[[str, int, int], None]


# ---------------------------------------------------------------- the image list
def list_image_names(image_dir) -> list[str]:
    """Sorted names (relative '/'-separated paths) of the image files below `image_dir`. One-line errors for a
    missing folder, a file, an unreadable folder (PermissionError names it) and a folder without images."""
    image_dir = Path(image_dir)
    if not image_dir.exists():
        raise FileNotFoundError(f"image folder not found: {image_dir}")
    if not image_dir.is_dir():
        raise NotADirectoryError(f"not a folder: {image_dir}")
    names = []

    def raise_error(e: OSError):
        raise e

    for root, dirs, files in os.walk(image_dir, onerror=raise_error):
        dirs.sort()
        rel = Path(root).relative_to(image_dir)
        for f in files:
            if Path(f).suffix.lower() in IMAGE_EXTENSIONS and (Path(root) / f).is_file():
                name = (rel / f).as_posix()
                if any(c.isspace() for c in name):
                    raise ValueError(f"image name '{name}' holds white space, which hloc pairs files split on: "
                                     "rename it")
                names.append(check_image_name(name))
    if not names:
        raise ImageError(f"no images found in {image_dir} (looked for {', '.join(sorted(IMAGE_EXTENSIONS))})")
    return sorted(names)


# ---------------------------------------------------------------- modes
def exhaustive_pairs(names: list[str]) -> list[tuple[str, str]]:
    return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]


def sequential_index_pairs(n: int, window: int) -> set[tuple[int, int]]:
    if window < 1:
        raise ValueError(f"--window must be at least 1, not {window}")
    return {(i, j) for i in range(n) for j in range(i + 1, min(n, i + window + 1))}


def retrieval_index_pairs(descriptors: np.ndarray, num_matched: int, queries=None, exclude_within: int = 0) -> set[tuple[int, int]]:
    """(i, j), i < j: for each query i (default: every image) its `num_matched` most similar images j != i by
    cosine similarity of the L2-normalised `descriptors` [n, D], leaving out |i - j| <= exclude_within. Ties go to
    the lower index, so the result does not depend on anything but the descriptors."""
    if num_matched < 1:
        raise ValueError(f"--num-matched must be at least 1, not {num_matched}")
    n = len(descriptors)
    sim = descriptors.astype(np.float64) @ descriptors.astype(np.float64).T
    idx = np.arange(n)
    out = set()
    for i in (range(n) if queries is None else queries):
        allowed = np.abs(idx - i) > exclude_within
        allowed[i] = False
        cand = idx[allowed]
        if not len(cand):
            continue
        order = cand[np.lexsort((cand, -sim[i, cand]))][:num_matched]
        out.update((min(i, int(j)), max(i, int(j))) for j in order)
    return out


# ---------------------------------------------------------------- the global descriptor
def local_descriptors(image_dir, names: list[str], max_keypoints: int = RETRIEVAL_KEYPOINTS,
                      long_side: int = RETRIEVAL_LONG_SIDE, progress: Progress | None = None) -> list[np.ndarray]:
    """RootSIFT descriptors [n_i, 128] of each image, described at `long_side` (downscaled only)."""
    from .features import SIFT
    from .io.images import decode_image, resize_long_side
    from .features import to_gray

    sift = SIFT(max_keypoints=max_keypoints, root=True)
    out = []
    for k, name in enumerate(names):
        image, _ = decode_image(Path(image_dir) / name)
        small, _ = resize_long_side(to_gray(image), long_side)
        out.append(np.asarray(sift.extract(small).descriptors, np.float32).reshape(-1, 128))
        if progress:
            progress("retrieval", k + 1, len(names))
    return out


def vocabulary(descriptors: list[np.ndarray], words: int = VOCABULARY, seed: int = 0,
               sample: int = KMEANS_SAMPLE) -> np.ndarray:
    """[k, 128] k-means centres (cv2.kmeans, k-means++ seeding, cv2's RNG seeded) of a fixed-seed sample of
    all the local descriptors; k = min(words, number of descriptors)."""
    import cv2

    data = np.concatenate([d for d in descriptors if len(d)] or [np.zeros((0, 128), np.float32)])
    if len(data) == 0:
        raise ValueError("no image has SIFT keypoints: retrieval needs textured images (use --mode exhaustive)")
    if len(data) > sample:
        data = data[np.sort(np.random.default_rng(seed).choice(len(data), sample, replace=False))]
    k = int(min(words, len(data)))
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    _, _, centres = cv2.kmeans(np.ascontiguousarray(data, np.float32), k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    return centres.astype(np.float32)


def vlad(descriptors: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """VLAD [k * D]: residuals to the nearest centre summed per centre, each block L2-normalised
    (intra-normalisation), signed square root, then L2-normalised as a whole. Zeros for no descriptors."""
    k, dim = centres.shape
    v = np.zeros((k, dim), np.float64)
    if len(descriptors):
        d = descriptors.astype(np.float64)
        c = centres.astype(np.float64)
        dist = (d * d).sum(1)[:, None] - 2 * d @ c.T + (c * c).sum(1)[None]
        nearest = dist.argmin(1)
        np.add.at(v, nearest, d - c[nearest])
    norms = np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where(norms > 0, v / np.maximum(norms, 1e-12), 0)
    v = np.sign(v) * np.sqrt(np.abs(v))
    v = v.reshape(-1)
    n = np.linalg.norm(v)
    return (v / n if n > 0 else v).astype(np.float32)


def global_descriptors(image_dir, names: list[str], words: int = VOCABULARY, seed: int = 0,
                       progress: Progress | None = None) -> np.ndarray:
    """[n, words * 128] VLAD descriptors of the images (module docstring)."""
    local = local_descriptors(image_dir, names, progress=progress)
    centres = vocabulary(local, words, seed)
    return np.stack([vlad(d, centres) for d in local])


# ---------------------------------------------------------------- the job
def make_pairs(image_dir, mode: str = "exhaustive", window: int = DEFAULT_WINDOW, loop_closures: int = 0,
               num_matched: int = DEFAULT_NUM_MATCHED, names: list[str] | None = None,
               progress: Progress | None = None) -> tuple[list[str], list[tuple[str, str]]]:
    """(image names, pairs) of the images below `image_dir` in `mode` (module docstring). Bad input (unknown mode,
    no images, window / loop closures / num_matched < 1) raises a one-line ValueError / OSError."""
    if mode not in MODES:
        raise ValueError(f"unknown pairs mode '{mode}': choose one of {', '.join(MODES)}")
    if loop_closures < 0:
        raise ValueError(f"--loop-closures must be 0 (off) or more, not {loop_closures}")
    if mode == "sequential" and window < 1:
        raise ValueError(f"--window must be at least 1, not {window}")
    if mode == "retrieval" or (mode == "sequential" and loop_closures):
        if num_matched < 1:
            raise ValueError(f"--num-matched must be at least 1, not {num_matched}")
    names = list_image_names(image_dir) if names is None else list(names)
    n = len(names)
    if mode == "exhaustive":
        return names, exhaustive_pairs(names)
    if mode == "sequential":
        index = sequential_index_pairs(n, window)
        if loop_closures and n > window + 1:
            desc = global_descriptors(image_dir, names, progress=progress)
            index |= retrieval_index_pairs(desc, num_matched, range(0, n, loop_closures), exclude_within=window)
    else:
        index = retrieval_index_pairs(global_descriptors(image_dir, names, progress=progress), num_matched) if n > 1 else set()
    return names, [(names[i], names[j]) for i, j in sorted(index)]


def pairs_text(pairs: list[tuple[str, str]]) -> str:
    return "".join(f"{a} {b}\n" for a, b in pairs)


def write_pairs(path, pairs: list[tuple[str, str]]) -> Path:
    """The hloc pairs file, written atomically (a reader never sees half of it)."""
    from .io.atomic import write_text_atomic

    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"pairs output {path} is a folder: give a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, pairs_text(pairs))
    return path
