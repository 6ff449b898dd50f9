"""`samcli prepare homography`: photos -> h5 of homography pairs with features and ground truth.

h5 schema (version 1): root attrs `schema_version`, `features`, `num_keypoints`, `descriptor_dim`,
`sampler` (JSON), `seed`, `split`; one group `/pairs/<id>` per pair with datasets `H_0to1` (3,3),
`H_src0/1` (3,3: source photo at SOURCE_LONG_SIDE -> view; older files lack them, sam.data.views redraws them),
`keypoints0/1` (K,2), `scores0/1` (K,), `descriptors0/1` (K,D) float16, `gt_matches0/1` (K,) int
(-1 unmatched, -2 ignored), for features that have them (SIFT) `scales0/1` (K,) keypoint size in pixels and
`oris0/1` (K,) orientation in radians (files written before 2026-12-20 lack them), optional `image0/1` (H,W) uint8,
and attr `source` (the photo's path).
"""
from __future__ import annotations

import contextlib
import hashlib
import re
import json
import multiprocessing as mp
import signal
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch

from ..cancel import check_cancelled
from ..features import build_extractor
from ..features.base import SHAPE_FIELDS, pair_shape_arrays
from ..geometry import homography_ground_truth
from ..io.atomic import atomic_output
from ..io.images import ImageError, list_images, read_image
from .homography import HomographyConfig, make_pair

SCHEMA_VERSION = 1
SHAPE_KEYS = tuple(f"{k}{i}" for k in SHAPE_FIELDS for i in (0, 1))  # optional: SIFT's keypoint size, orientation
SOURCE_LONG_SIDE = 1600  # photos are decoded once per worker and kept at this size


def source_group(path: Path) -> str:
    """Photos that are variants of one picture (resolutions, dark versions) share a group, so a
    train/val split by group never puts the same scene on both sides."""
    parts = path.parts
    if "contents" in parts:  # KDE wallpaper packages: NAME/contents/images*/WxH.ext
        return parts[parts.index("contents") - 1]
    stem = path.stem.lower()
    for token in ("-dark", "_dark", "-light", "_light", "-night", "-day", "-morning", "-evening"):
        stem = stem.replace(token, "")
    stem = re.sub(r"[-_][dl]$", "", stem)  # GNOME's NAME-d / NAME-l pairs
    return re.sub(r"[-_]?\d+x\d+$", "", stem)  # NAME-1920x1080


def split_by_source(images: list[Path], val_fraction: float, seed: int):
    """(train, val) image lists; a group goes to val when its seeded hash falls below val_fraction."""
    if val_fraction <= 0:
        return images, []
    train, val = [], []
    for p in images:
        h = hashlib.sha1(f"{seed}:{source_group(p)}".encode()).digest()
        (val if int.from_bytes(h[:4], "little") / 2**32 < val_fraction else train).append(p)
    groups = sorted({source_group(p) for p in images})
    if len(groups) > 1 and (not val or not train):  # tiny folders: one group out, the rest in
        held = groups[0]
        val = [p for p in images if source_group(p) == held]
        train = [p for p in images if source_group(p) != held]
    return train, val


def source_size(w: int, h: int) -> tuple[int, int]:
    """(W, H) at which a W x H photo is sampled: downscaled to SOURCE_LONG_SIDE (the sampler's geometry is in
    these pixels)."""
    s = min(1.0, SOURCE_LONG_SIDE / max(h, w))
    return (round(w * s), round(h * s)) if s < 1.0 else (w, h)


_WORKER = {}


def _init_pool_worker(*init):
    # Pool.terminate() stops workers with SIGTERM: a parent that blocks SIGTERM (some job runners do; forked
    # children inherit the mask) would otherwise leave the pool waiting forever for its workers.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGTERM])
    torch.set_num_threads(1)  # one process per core: learned extractors must not oversubscribe them
    _init_worker(*init)


def _init_worker(features, num_keypoints, cfg_dict, superpoint_weights, as_matched=False):
    cv2.setNumThreads(1)
    _WORKER["extractor"] = build_extractor(features, num_keypoints, superpoint_weights, as_matched=as_matched)
    _WORKER["cfg"] = HomographyConfig.from_dict(cfg_dict)
    _WORKER["num_keypoints"] = num_keypoints
    _WORKER["cache"] = {}


def _load_photo(path: str):
    cache = _WORKER["cache"]
    if path not in cache:
        try:
            img = read_image(path, grayscale=True)
        except ImageError:
            img = None
        if img is not None:
            size = source_size(img.shape[1], img.shape[0])
            if size != (img.shape[1], img.shape[0]):
                img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            if min(img.shape) < 64:
                img = None
        if len(cache) >= 2:
            cache.pop(next(iter(cache)))
        cache[path] = img
    return cache[path]


def _texture(path: str) -> int:
    """SIFT keypoints on the photo at 640 px: smooth renders (gradients, logos) give too few to train on."""
    photo = _load_photo(path)
    if photo is None:
        return -1
    h, w = photo.shape
    s = 640 / max(h, w)
    small = cv2.resize(photo, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return len(cv2.SIFT_create(contrastThreshold=0.02).detect(small, None))


def _run(fn, tasks, init, workers, chunksize=8):
    """map fn over tasks in `workers` processes (or inline); yields results in order."""
    if workers > 1:
        with mp.get_context("fork").Pool(workers, initializer=_init_pool_worker, initargs=init) as pool:
            for result in pool.imap(fn, tasks, chunksize=chunksize):
                check_cancelled()
                yield result
    else:
        _init_worker(*init)
        for task in tasks:
            check_cancelled()
            yield fn(task)


def _make_one(task):
    index, path, seed = task
    photo = _load_photo(path)
    if photo is None:
        return index, path, None
    rng = np.random.default_rng([seed, index])
    return index, path, make_pair(photo, _WORKER["cfg"], _WORKER["extractor"], _WORKER["num_keypoints"], rng)


def add_scale_ori(src, dst, workers: int = 1, max_pairs: int | None = None, progress=None) -> dict:
    """A copy of the SIFT homography pair file `src`, written before pair files stored keypoint sizes and
    orientations, with scales0/1 and oris0/1 added (only its first `max_pairs` pairs, when given). Each pair is drawn
    again from its photo (attr `source`) with its seed, as `write_pairs` drew it; the draw must give the stored
    keypoints and descriptors exactly, else ValueError (another photo, OpenCV or sampler: the file cannot be
    completed). Returns counts."""
    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise FileExistsError(f"{dst} exists: give a new file name (nothing is overwritten)")
    with h5py.File(src, "r") as f:
        attrs = dict(f.attrs)
        if attrs.get("schema_version") != SCHEMA_VERSION or "format" in attrs or "pairs" not in f:
            raise ValueError(f"{src} is not a homography pair file (schema version {SCHEMA_VERSION})")
        if attrs.get("features") not in ("sift", "rootsift"):
            raise ValueError(f"{src} holds {attrs.get('features')} features: only SIFT has sizes and orientations")
        keys = sorted(f["pairs"])[:max_pairs]
        # the tasks of write_pairs: a pair's group is named by its index in the draw
        tasks = [(int(k), str(f["pairs"][k].attrs["source"]), int(attrs["seed"])) for k in keys]
    key_of = {int(k): k for k in keys}
    init = (str(attrs["features"]), int(attrs["num_keypoints"]), json.loads(attrs["sampler"]), None)
    with atomic_output(dst) as tmp:
        with h5py.File(src, "r") as f_src, h5py.File(tmp, "w") as f:
            f.attrs.update(f_src.attrs)
            group = f.create_group("pairs")
            for key in keys:
                f_src.copy(f_src["pairs"][key], group, key)
        with h5py.File(tmp, "r+") as f:
            for index, _, pair in _run(_make_one, tasks, init, workers):
                key = key_of[index]
                g = f["pairs"][key]
                if pair is None:
                    raise ValueError(f"pair {key}: its photo {g.attrs['source']} cannot be read")
                same = all(np.array_equal(g[k][()], pair[k]) for k in ("keypoints0", "keypoints1")) and all(
                    np.array_equal(g[k][()], pair[k].astype(np.float16)) for k in ("descriptors0", "descriptors1"))
                if not same:
                    raise ValueError(f"pair {key} of {src} does not draw again as stored: its scales cannot be added")
                for k in SHAPE_KEYS:
                    g.create_dataset(k, data=pair[k])
                if progress:
                    progress()
    return {"pairs": len(keys)}


def _write_pair(group: h5py.Group, pair: dict, source: str, store_images: bool):
    for key in ("H_0to1", "H_src0", "H_src1", "image_size0", "image_size1", "keypoints0", "keypoints1", "scores0", "scores1",
                "gt_matches0", "gt_matches1", *SHAPE_KEYS):
        if key in pair:  # H_src0/1: drawn pairs; image_size0/1: pairs of images of their own size (capture pairs)
            group.create_dataset(key, data=pair[key])
    for key in ("descriptors0", "descriptors1"):
        group.create_dataset(key, data=pair[key].astype(np.float16))
    if store_images:
        for key in ("image0", "image1"):
            group.create_dataset(key, data=pair[key], compression="gzip", compression_opts=1)
    group.attrs["source"] = source


def write_pairs(out: Path, images: list[Path], num_pairs: int, num_keypoints: int, features: str,
                cfg: HomographyConfig, seed: int, workers: int = 1, store_images: bool = False,
                split: str = "train", superpoint_weights: str | None = None, progress=None, atomic: bool = True,
                as_matched: bool = False) -> dict:
    """Generate `num_pairs` pairs from `images` into `out` (atomically; atomic=False: `out` is already a
    temporary path of the caller's). `as_matched`: features extracted as `samcli match` extracts them (ALIKED: long
    side 1024, upsampled; `sam.features.AsMatched`), else at the views' own size. Returns counts."""
    if not images:
        raise ImageError(f"no photos left for the {split} split")
    # Consecutive pairs share a photo, so each worker decodes each photo about once.
    tasks = [(i, str(images[i * len(images) // num_pairs]), seed) for i in range(num_pairs)]
    init = (features, num_keypoints, cfg.to_dict(), superpoint_weights, as_matched)
    skipped_images, written = set(), 0
    with (atomic_output(out) if atomic else contextlib.nullcontext(out)) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, features=features, num_keypoints=num_keypoints,
                       sampler=json.dumps(cfg.to_dict()), seed=seed, split=split,
                       extraction="as-matched" if as_matched else "own-size")
        pairs = f.create_group("pairs")
        for index, path, pair in _run(_make_one, tasks, init, workers):
            if pair is None:
                skipped_images.add(path)
            else:
                if written == 0:
                    f.attrs["descriptor_dim"] = pair["descriptors0"].shape[1]
                _write_pair(pairs.create_group(f"{index:07d}"), pair, path, store_images)
                written += 1
            if progress:
                progress()
        if written == 0:
            raise ImageError("no readable images: nothing written")
    return {"pairs": written, "skipped_images": sorted(skipped_images)}


def _capture_one(task):
    """One pair of a capture set -> (index, photo, pair dict as make_pair gives it, with image_size0/1)."""
    index, path0, path1, H_0to1, source, seed = task
    ex, num_keypoints = _WORKER["extractor"], _WORKER["num_keypoints"]
    rng = np.random.default_rng([seed, index])  # the padding keypoints
    images = [read_image(p, grayscale=True) for p in (path0, path1)]
    feats = [ex.extract(img, pad_to=num_keypoints, rng=rng) for img in images]
    cfg = _WORKER["cfg"]  # the default sampler's: only its ground-truth radii
    gt0, gt1 = homography_ground_truth(feats[0].keypoints, feats[1].keypoints, H_0to1, cfg.positive_px, cfg.negative_px)
    pair = {"H_0to1": H_0to1, "gt_matches0": gt0, "gt_matches1": gt1, **pair_shape_arrays(*feats)}
    for i, (f, img) in enumerate(zip(feats, images)):
        pair.update({f"keypoints{i}": f.keypoints, f"scores{i}": f.scores, f"descriptors{i}": f.descriptors,
                     f"image_size{i}": np.array([img.shape[1], img.shape[0]], np.float32)})
    return index, source, pair


def pair_file_from_capture(capture_dir, out, num_keypoints: int = 512, features: str = "aliked", workers: int = 1,
                           as_matched: bool = True, superpoint_weights: str | None = None, overwrite: bool = False,
                           progress=None) -> dict:
    """A training pair file (this module's schema) of a capture set (`samcli prepare capture-pairs`): each pair's
    JPEG images, their features (`as_matched`: as `samcli match` extracts them) padded to `num_keypoints`, the set's
    true homography, and ground truth at the homography pairs' radii; each view's own size in image_size0/1. For
    training on camera-like changes (tilt, zoom to 2x, exposure, blur, noise, JPEG) that the homography sampler does
    not draw. Returns counts."""
    from .capture import HOMOGRAPHIES_FILE, IMAGES_DIR, PAIRS_FILE, SETTINGS_FILE, read_homographies
    from ..io import hloc

    capture_dir, out = Path(capture_dir), Path(out)
    if not (capture_dir / PAIRS_FILE).is_file():
        raise FileNotFoundError(f"{capture_dir} has no {PAIRS_FILE}: not a capture set (samcli prepare capture-pairs)")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    pairs = hloc.read_pairs(capture_dir / PAIRS_FILE)
    homographies = read_homographies(capture_dir / HOMOGRAPHIES_FILE, pairs)
    settings = json.loads((capture_dir / SETTINGS_FILE).read_text())
    photo_of = {(r["name0"], r["name1"]): r["photo"] for r in settings["pairs"]}
    seed = int(settings["seed"])
    tasks = [(i, str(capture_dir / IMAGES_DIR / n0), str(capture_dir / IMAGES_DIR / n1), homographies[(n0, n1)],
              photo_of[(n0, n1)], seed) for i, (n0, n1) in enumerate(pairs)]
    init = (features, num_keypoints, HomographyConfig().to_dict(), superpoint_weights, as_matched)
    sampler = {"capture_set": str(capture_dir), "strength": settings["strength"], "capture": settings["config"]}
    with atomic_output(out) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, features=features, num_keypoints=num_keypoints,
                       sampler=json.dumps(sampler), seed=seed, split="train",
                       extraction="as-matched" if as_matched else "own-size")
        group = f.create_group("pairs")
        for index, source, pair in _run(_capture_one, tasks, init, workers, chunksize=1):
            if index == 0:
                f.attrs["descriptor_dim"] = pair["descriptors0"].shape[1]
            _write_pair(group.create_group(f"{index:07d}"), pair, source, store_images=False)
            if progress:
                progress()
    return {"pairs": len(tasks)}


def prepare_homography(image_dirs, out, num_pairs, num_keypoints=512, features="rootsift", seed=0, workers=1,
                       val_fraction=0.0, val_out=None, cfg: HomographyConfig | None = None, store_images=False,
                       overwrite=False, superpoint_weights=None, min_texture=100, split_seed=0,
                       only_val=False, exclude_from=(), progress=None, as_matched=False) -> dict:
    """Split photos by source, then write the train file (and the val file when val_fraction > 0)."""
    cfg = cfg or HomographyConfig()
    out = Path(out)
    val_out = Path(val_out) if val_out else out.with_name(out.stem + "_val" + out.suffix)
    if only_val and val_fraction <= 0:
        raise ValueError("--only-val needs --val-fraction > 0 (it selects the held-out photos)")
    targets = [val_out] if only_val else [out] + ([val_out] if val_fraction > 0 else [])
    for t in targets:
        if t.exists() and not overwrite:
            raise FileExistsError(f"{t} exists (use --overwrite to replace it)")
    images = list_images(image_dirs)
    if exclude_from:  # never evaluate on a photo another pair file (e.g. the train split) was made from
        used = set()
        for other in exclude_from:
            with h5py.File(other, "r") as f:
                used |= {str(f["pairs"][k].attrs["source"]) for k in f["pairs"]}
        used_groups = {source_group(Path(p)) for p in used}
        images = [p for p in images if str(p) not in used and source_group(p) not in used_groups]
        if not images:
            raise ImageError("every image is excluded by --exclude-from")
    init = (features, num_keypoints, cfg.to_dict(), superpoint_weights)
    counts = list(_run(_texture, [str(p) for p in images], init, workers, chunksize=1))
    unreadable = [str(p) for p, c in zip(images, counts) if c < 0]
    usable = [p for p, c in zip(images, counts) if c >= min_texture]
    if len(unreadable) == len(images):
        raise ImageError(f"none of the {len(images)} images is readable (e.g. {unreadable[0]})")
    if not usable:
        raise ImageError(f"none of the {len(images)} images has enough texture (>= {min_texture} SIFT keypoints at 640 px)")
    train, val = split_by_source(usable, val_fraction, split_seed)
    report = {"images": len(images), "unreadable": unreadable, "textureless": len(images) - len(usable) - len(unreadable),
              "train_images": len(train), "val_images": len(val)}
    if only_val:  # e.g. a hard evaluation set drawn from the same held-out photos
        report["val"] = write_pairs(val_out, val, num_pairs, num_keypoints, features, cfg, seed + 1_000_003,
                                    workers, store_images, "val", superpoint_weights, progress, as_matched=as_matched)
        return report
    n_val = int(round(num_pairs * val_fraction)) if val else 0
    with contextlib.ExitStack() as stack:  # both files or neither: an interrupted run leaves no train file alone
        tmp_out = stack.enter_context(atomic_output(out))
        tmp_val = stack.enter_context(atomic_output(val_out)) if val else None
        report["train"] = write_pairs(tmp_out, train, num_pairs - n_val, num_keypoints, features, cfg, seed,
                                      workers, store_images, "train", superpoint_weights, progress, atomic=False,
                                      as_matched=as_matched)
        if val:
            # A different seed stream: val pairs never repeat a train draw.
            report["val"] = write_pairs(tmp_val, val, max(n_val, 1), num_keypoints, features, cfg, seed + 1_000_003,
                                        workers, store_images, "val", superpoint_weights, progress, atomic=False,
                                        as_matched=as_matched)
    return report
