"""Reading the h5 pair files written by `samcli prepare homography` as torch batches."""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import torch

from ..features.base import SHAPE_FIELDS
from ..geometry import homography_ground_truth
from .prepare import SCHEMA_VERSION, SHAPE_KEYS

# written by sam.data.teacher (kept here so that reading a pair file needs no teacher code)
TEACHER_KEYS = ("teacher_idx0", "teacher_logp0", "teacher_idx1", "teacher_logp1")
KEYS = ("keypoints0", "keypoints1", "scores0", "scores1", "descriptors0", "descriptors1",
        "gt_matches0", "gt_matches1")
# the ground truth geometry: a homography (`prepare homography`) or depth pairs' pose and intrinsics
# (`prepare depth-pairs`, sam.data.megadepth.pair_file)
DEPTH_KEYS = ("T_0to1", "K0", "K1", "image_size0", "image_size1")
GEOMETRY_KEYS = ("H_0to1", *DEPTH_KEYS)
DEFAULT_IMAGE_SIZE = (640.0, 480.0)  # the views of `prepare homography` when the file stores no images


def image_sizes(group: h5py.Group) -> tuple[tuple[float, float], tuple[float, float]]:
    """(W, H) of both views of a pair group: stored sizes (depth pairs), else the stored images, else the default."""
    if "image_size0" in group:
        return tuple(tuple(float(v) for v in np.asarray(group[f"image_size{i}"])) for i in (0, 1))
    if "image0" in group:
        return tuple((float(group[f"image{i}"].shape[1]), float(group[f"image{i}"].shape[0])) for i in (0, 1))
    return DEFAULT_IMAGE_SIZE, DEFAULT_IMAGE_SIZE


def open_pairs(path) -> h5py.File:
    """Open a pair file, with clear errors for missing, truncated or foreign files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pair file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"not a readable h5 file: {path}") from e
    if "pairs" not in f or f.attrs.get("schema_version") != SCHEMA_VERSION:
        f.close()
        raise ValueError(f"{path} is not a SAM pair file (schema version {SCHEMA_VERSION})")
    return f


class PairDataset(torch.utils.data.Dataset):
    """Pairs of an h5 file; item i is a dict of tensors (descriptors as float32), with the file's geometry
    keys (H_0to1 for homography pairs; T_0to1, K0/K1, image_size0/1 for depth pairs).

    `ground_truth_px` (positive, negative): the ground truth of homography pairs is recomputed from H_0to1 at
    these radii instead of read (`prepare homography` stores 3, 5 px); depth pairs keep their stored labels,
    which need the depth maps. `ties_by_descriptor`: recomputed so that keypoints at one position (SIFT's
    orientation twins) are paired by descriptor similarity, not by index (sam.geometry.homography_ground_truth);
    at the stored radii unless `ground_truth_px` says others."""

    def __init__(self, path, max_pairs: int | None = None, ground_truth_px: tuple[float, float] | None = None,
                 ties_by_descriptor: bool = False):
        self.path = str(path)
        if ground_truth_px is not None and not 0 < ground_truth_px[0] <= ground_truth_px[1]:
            raise ValueError(f"ground-truth radii need 0 < positive <= negative, got {tuple(ground_truth_px)}")
        if ties_by_descriptor and ground_truth_px is None:
            ground_truth_px = (3.0, 5.0)
        self.ground_truth_px = ground_truth_px
        self.ties_by_descriptor = ties_by_descriptor
        with open_pairs(self.path) as f:
            self.keys = sorted(f["pairs"].keys())
            self.attrs = dict(f.attrs)
        if max_pairs:
            self.keys = self.keys[:max_pairs]
        if not self.keys:
            raise ValueError(f"{self.path} holds no pairs")
        self._file = None

    def __len__(self):
        return len(self.keys)

    def __getitem__(self, i: int) -> dict:
        if self._file is None:  # opened lazily: one handle per process
            self._file = h5py.File(self.path, "r")
        g = self._file["pairs"][self.keys[i]]
        item = {k: torch.from_numpy(np.asarray(g[k])) for k in KEYS}
        for k in (*GEOMETRY_KEYS, *SHAPE_KEYS):
            if k in g:
                item[k] = torch.from_numpy(np.asarray(g[k]))
        for k in TEACHER_KEYS:  # sam.data.teacher labels, where the file has them
            if k in g:
                item[k] = torch.from_numpy(np.asarray(g[k])).long() if "idx" in k else torch.from_numpy(np.asarray(g[k])).float()
        for k in ("descriptors0", "descriptors1", "keypoints0", "keypoints1", "scores0", "scores1", *SHAPE_KEYS):
            if k in item:
                item[k] = item[k].float()
        if self.ground_truth_px is not None and "H_0to1" in item:
            descriptors = ((item["descriptors0"].numpy(), item["descriptors1"].numpy()) if self.ties_by_descriptor
                           else (None, None))
            gt0, gt1 = homography_ground_truth(item["keypoints0"].numpy(), item["keypoints1"].numpy(),
                                               item["H_0to1"].numpy(), *self.ground_truth_px, *descriptors)
            item["gt_matches0"], item["gt_matches1"] = torch.from_numpy(gt0), torch.from_numpy(gt1)
        item["image_size"] = torch.tensor(image_sizes(g)[0])
        return item


def collate(items: list[dict]) -> dict:
    """Stack the keys that every item has: a batch that mixes homography and depth pairs keeps what both
    kinds share (features, ground-truth matches, teacher labels) and drops H_0to1 / T_0to1."""
    keys = [k for k in items[0] if all(k in it for it in items[1:])]
    return {k: torch.stack([it[k] for it in items]) for k in keys}


def to_model_input(batch: dict, mask_padding: bool = False) -> dict:
    """A collated batch -> the model's {"image0": {...}, "image1": {...}} input, with scales / oris where the batch
    has them (SIFT). With `mask_padding`, the random keypoints that fill each image up to K (score 0) are masked out,
    as if they were not there."""
    out = {f"image{i}": {"keypoints": batch[f"keypoints{i}"], "descriptors": batch[f"descriptors{i}"],
                         "scores": batch[f"scores{i}"], "image_size": batch.get(f"image_size{i}", batch["image_size"]),
                         **{k: batch[f"{k}{i}"] for k in SHAPE_FIELDS if f"{k}{i}" in batch}}
           for i in (0, 1)}
    if mask_padding:
        for i in (0, 1):
            out[f"image{i}"]["mask"] = batch[f"scores{i}"] > 0
    return out


def ignore_padding(gt_matches: torch.Tensor, scores: torch.Tensor, other_scores: torch.Tensor) -> torch.Tensor:
    """Ground truth [B, M] with padding keypoints (score 0), and matches to padding keypoints of the other
    image, marked ignored (-2)."""
    partner_real = other_scores.gather(1, gt_matches.clamp(min=0)) > 0
    keep = (scores > 0) & ((gt_matches < 0) | partner_real)
    return torch.where(keep, gt_matches, torch.full_like(gt_matches, -2))
