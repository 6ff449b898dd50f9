"""Recombined views: every two views of one photo in a homography pair file form a training pair.

`prepare homography` draws about a dozen pairs per photo (consecutive draws share it), so a file of n draws holds
2n views whose geometry relative to the photo is known exactly: H_src_to_view, stored by `prepare` as `H_src0` /
`H_src1` or, in older files, recomputed from the sampler's seed and the photo's size (and checked against the
stored H_0to1). Any two views a, b of one photo are then a pair with H_a_to_b = H_src_b · H_src_a⁻¹ and ground
truth from their stored keypoints: the 2,210 draws of a 180-photo file become ~40,000 pairs for no extraction.
Pairs of too little overlap or too much scale change (beyond what the sampler draws) are left out.
"""
from __future__ import annotations

import json
from collections import defaultdict

import cv2
import h5py
import numpy as np
import torch

from ..features.base import SHAPE_FIELDS
from ..geometry import homography_ground_truth
from ..io.images import ImageError, decode_image
from .homography import HomographyConfig, sample_pair_geometry
from .pairs import open_pairs
from .prepare import source_size

default_conf = {
    "enabled": False,           # train on recombined views instead of the file's pairs
    "min_overlap": 0.25,        # fraction of each view inside the other (the sampler's pairs: 1st percentile)
    "max_scale_change": 2.2,    # sqrt|det| of H at the image centre, either way (the sampler's pairs: 99th pct.)
}


def sampler_config(attrs) -> HomographyConfig:
    """The sampler a pair file was drawn with (its `sampler` attribute)."""
    return HomographyConfig.from_dict(json.loads(attrs["sampler"]))


def _photo_size(path: str) -> tuple[int, int]:
    """(W, H) of a photo as `prepare` sampled it (after EXIF rotation; decoded at reduced size: only the size
    is needed)."""
    try:
        return source_size(*decode_image(path)[1])
    except ImageError as e:
        raise FileNotFoundError(f"cannot recover the view geometry: {e}") from e


def view_homographies(f: h5py.File, keys: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """pair key -> (H_src_to_0, H_src_to_1). Stored ones are read; otherwise redrawn from (seed, index) and the
    photo's size, as `prepare` drew them. The photos must be the files `prepare` read (a uniform resize is
    harmless: every view scales with the photo); the redraw is refused unless it reproduces the stored H_0to1,
    which catches a changed sampler (H_0to1 itself does not depend on the photo's size)."""
    cfg, seed, sizes, out = sampler_config(f.attrs), int(f.attrs["seed"]), {}, {}
    for k in keys:
        g = f["pairs"][k]
        if "H_src0" in g:
            out[k] = (np.asarray(g["H_src0"]), np.asarray(g["H_src1"]))
            continue
        src = str(g.attrs["source"])
        if src not in sizes:
            sizes[src] = _photo_size(src)
        H0, H1, H_0to1 = sample_pair_geometry(sizes[src], cfg, np.random.default_rng([seed, int(k)]))
        if not np.allclose(H_0to1, np.asarray(g["H_0to1"]), rtol=1e-6, atol=1e-9):
            raise ValueError(f"cannot recover the view geometry of pair {k} in {f.filename}: the sampler changed "
                             "since the file was written (rewrite it with samcli prepare homography)")
        out[k] = (H0, H1)
    return out


def _overlap(H: np.ndarray, wh: tuple[int, int]) -> float:
    """Fraction of a view's area that H maps inside the other view (0 when the warped frame folds)."""
    w, h = wh
    frame = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    warped = cv2.perspectiveTransform(frame[None].astype(np.float64), H)[0].astype(np.float32)
    if not np.isfinite(warped).all() or not cv2.isContourConvex(warped):
        return 0.0
    area, _ = cv2.intersectConvexConvex(warped, frame)
    return float(area) / (w * h)


def _scale_change(H: np.ndarray, wh: tuple[int, int]) -> float:
    """sqrt|det| of H's Jacobian at the image centre: the area zoom from one view to the other."""
    c = np.array([wh[0] / 2, wh[1] / 2, 1.0])
    p = H @ c
    J = (H[:2, :2] * p[2] - np.outer(p[:2], H[2, :2])) / p[2] ** 2
    return float(np.sqrt(abs(np.linalg.det(J))))


def plan_view_pairs(views_by_photo: dict, wh: tuple[int, int], min_overlap: float, max_scale_change: float):
    """[(view_a, view_b, H_a_to_b)] for every two views of a photo that overlap enough both ways and whose scale
    change is within bounds; a view is (pair key, 0|1). The file's own pairs are always kept."""
    plan = []
    for views in views_by_photo.values():
        for i in range(len(views)):
            for j in range(i + 1, len(views)):
                (va, Ha), (vb, Hb) = views[i], views[j]
                H = Hb @ np.linalg.inv(Ha)
                H = H / H[2, 2]
                if va[0] != vb[0]:
                    s = _scale_change(H, wh)
                    if not (1 / max_scale_change <= s <= max_scale_change):
                        continue
                    if min(_overlap(H, wh), _overlap(np.linalg.inv(H), wh)) < min_overlap:
                        continue
                plan.append((va, vb, H))
    return plan


class ViewPairDataset(torch.utils.data.Dataset):
    """Recombined views of a pair file; items have the keys of sam.data.pairs.PairDataset (no teacher labels:
    the teacher labelled the file's pairs only)."""

    def __init__(self, path, max_pairs: int | None = None, min_overlap: float = default_conf["min_overlap"],
                 max_scale_change: float = default_conf["max_scale_change"]):
        self.path = str(path)
        with open_pairs(self.path) as f:
            keys = sorted(f["pairs"].keys())[:max_pairs] if max_pairs else sorted(f["pairs"].keys())
            self.attrs = {k: v for k, v in f.attrs.items() if k != "teacher"}
            self.cfg = sampler_config(f.attrs)
            homographies = view_homographies(f, keys)
            by_photo = defaultdict(list)
            for k in keys:
                src = str(f["pairs"][k].attrs["source"])
                by_photo[src] += [((k, 0), homographies[k][0]), ((k, 1), homographies[k][1])]
        self.plan = plan_view_pairs(by_photo, self.cfg.size, min_overlap, max_scale_change)
        self.num_draws = len(keys)
        self._file = None

    def __len__(self):
        return len(self.plan)

    def _view(self, view) -> dict:
        g = self._file["pairs"][view[0]]
        i = view[1]
        return {name: torch.from_numpy(np.asarray(g[f"{name}{i}"])).float()
                for name in ("keypoints", "scores", "descriptors", *SHAPE_FIELDS) if f"{name}{i}" in g}

    def __getitem__(self, i: int) -> dict:
        if self._file is None:  # opened lazily: one handle per process
            self._file = h5py.File(self.path, "r")
        va, vb, H = self.plan[i]
        a, b = self._view(va), self._view(vb)
        gt0, gt1 = homography_ground_truth(a["keypoints"].numpy(), b["keypoints"].numpy(), H,
                                           self.cfg.positive_px, self.cfg.negative_px)
        item = {f"{name}{j}": v[name] for j, v in ((0, a), (1, b)) for name in a if name in b}
        item.update(gt_matches0=torch.from_numpy(gt0), gt_matches1=torch.from_numpy(gt1),
                    H_0to1=torch.from_numpy(H.astype(np.float64)),
                    image_size=torch.tensor([float(self.cfg.size[0]), float(self.cfg.size[1])]))
        return item

