"""Pair augmentation at training time: new inputs from stored pairs, at no extraction cost.

A fixed pair file is seen many times, and the matcher memorises it and its pair order: the release trained without
these (SAM-ALIKED r3) scores F1 87 on pairs it trained on, 66 on fresh draws of the same photos and
47 on validation pairs with the images exchanged (LightGlue: 85, 77, 72; README "Pair augmentation"). Each transform
keeps the ground truth exact:
- swap: image 0 and image 1 exchange roles (the model's MLPs for image 0 and image 1 differ, and `prepare` always
  makes view 0 the axis-aligned crop);
- keypoint subsets: each image keeps a random subset of its keypoints, so the competitors of every match change;
  a match whose partner is dropped becomes unmatched (-1), teacher entries pointing at dropped keypoints are
  removed (the rest renormalise in the loss, sam.model.losses);
- flip: both images mirrored left-right (keypoints, homography, intrinsics), so layouts are not memorised;
- descriptor noise: each descriptor gets isotropic Gaussian noise of a random relative norm (drawn per pair, up to
  `descriptor_noise`) and keeps its norm, so appearance alone decides fewer matches and the positions and the other
  keypoints must (the shipped model loses 4.7 recall points when positions are scrambled, LightGlue 68: README
  "Attention that attends"). Teacher labels stay those of the clean descriptors: the target is what the peer saw.

`augment_pairs(items, conf, generator)` works on a batch's items before collation, so one keypoint count per side
holds for the whole batch; the trainer seeds the generator from (seed, step, rank), so a resumed run draws the same.
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import h5py
import numpy as np
import torch

from ..features.base import SHAPE_FIELDS
from .pairs import open_pairs

default_conf = {
    "enabled": False,
    "swap": 0.5,                 # probability of exchanging the two images of a pair
    "keep_keypoints": [1.0, 1.0],  # fraction of each image's keypoints kept, drawn uniformly per batch and side
    "keep_multiple": 32,         # kept counts rounded to a multiple of this (1: any count): few distinct batch
                                 # shapes, so oneDNN's per-shape kernels are reused (README "Training throughput")
    "flip": 0.0,                 # probability of mirroring both images left-right
    "descriptor_noise": 0.0,     # largest relative norm |noise| / |descriptor| (drawn uniformly per pair); 0: off
}

_SIDE_KEYS = ("keypoints", "scores", "descriptors", "gt_matches", "teacher_idx", "teacher_logp", "K", "image_size",
              *SHAPE_FIELDS)


def _side_name(name: str) -> str | None:
    """'keypoints0' -> 'keypoints1' for per-image datasets and attributes of a pair group, else None."""
    if name[-1:] in ("0", "1") and name[:-1] in (*_SIDE_KEYS, "H_src", "image"):
        return name[:-1] + str(1 - int(name[-1]))
    return None


def check_conf(conf: dict) -> None:
    lo, hi = conf["keep_keypoints"]
    if not 0.0 < lo <= hi <= 1.0:
        raise ValueError(f"data.augment.keep_keypoints must be [lo, hi] with 0 < lo <= hi <= 1, not {conf['keep_keypoints']}")
    if not (isinstance(conf["keep_multiple"], int) and conf["keep_multiple"] >= 1):
        raise ValueError(f"data.augment.keep_multiple must be a whole number >= 1, not {conf['keep_multiple']}")
    for key in ("swap", "flip"):
        if not 0.0 <= conf[key] <= 1.0:
            raise ValueError(f"data.augment.{key} is a probability, not {conf[key]}")
    if not 0.0 <= conf["descriptor_noise"] <= 10.0:
        raise ValueError(f"data.augment.descriptor_noise is a relative norm in [0, 10], not {conf['descriptor_noise']}")


def image_size(item: dict, i: int) -> torch.Tensor:
    """(W, H) of image i of a pair item (depth pairs store both; homography pairs share `image_size`)."""
    return item.get(f"image_size{i}", item["image_size"])


def swap_images(item: dict) -> dict:
    """The same pair with image 0 and image 1 exchanged (geometry inverted)."""
    out = {_side_name(key) or key: value for key, value in item.items()}
    if "H_0to1" in item:
        out["H_0to1"] = torch.linalg.inv(item["H_0to1"])
    if "T_0to1" in item:
        out["T_0to1"] = torch.linalg.inv(item["T_0to1"])
    out["image_size"] = image_size(item, 1)
    return out


def flip_images(item: dict) -> dict:
    """Both images mirrored left-right: x -> W - x (orientations pi - a). The ground truth is by index, so it stays exact; H_0to1 and
    K0 / K1 take the same mirror, so the stored geometry stays that of the mirrored keypoints."""
    out = dict(item)
    A = []
    for i in (0, 1):
        W = float(image_size(item, i)[0])
        kp = item[f"keypoints{i}"].clone()
        kp[:, 0] = W - kp[:, 0]
        out[f"keypoints{i}"] = kp
        if f"oris{i}" in item:  # a direction (cos a, sin a) mirrored in x is (-cos a, sin a): angle pi - a
            out[f"oris{i}"] = torch.remainder(math.pi - item[f"oris{i}"], 2 * math.pi)
        A.append(torch.tensor([[-1.0, 0.0, W], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64))
        if f"K{i}" in item:  # x' = A K X: the mirrored camera
            out[f"K{i}"] = (A[i].to(item[f"K{i}"].dtype) @ item[f"K{i}"])
    if "H_0to1" in item:
        H = item["H_0to1"]
        out["H_0to1"] = (A[1] @ H.double() @ torch.linalg.inv(A[0])).to(H.dtype)
    return out


def noise_descriptors(item: dict, strength: float, generator: torch.Generator) -> dict:
    """Descriptors [K, D] of both images plus Gaussian noise of norm `strength` x their own, rescaled to the
    original norm (zero descriptors, i.e. padding, stay zero)."""
    out = dict(item)
    for i in (0, 1):
        d = item[f"descriptors{i}"]
        d32 = d.float()
        norm = d32.norm(dim=-1, keepdim=True)
        noise = torch.randn(d32.shape, generator=generator)
        noise = noise / noise.norm(dim=-1, keepdim=True).clamp(min=1e-12) * norm * strength
        noisy = d32 + noise
        noisy = noisy / noisy.norm(dim=-1, keepdim=True).clamp(min=1e-12) * norm
        out[f"descriptors{i}"] = noisy.to(d.dtype)
    return out


def _reindex(values: torch.Tensor, new_index: torch.Tensor) -> torch.Tensor:
    """Indices into the other image (>= 0) mapped to its kept keypoints' new indices; dropped partners -> -1,
    negative codes (-1 unmatched, -2 ignored) unchanged."""
    mapped = new_index[values.clamp(min=0)]
    return torch.where(values >= 0, mapped, values)


def subset_keypoints(item: dict, keep0: torch.Tensor, keep1: torch.Tensor) -> dict:
    """The pair restricted to keypoints keep0 [M'] of image 0 and keep1 [N'] of image 1 (sorted indices)."""
    out = dict(item)
    keeps = (keep0, keep1)
    new_index = []
    for i in (0, 1):
        n = item[f"keypoints{i}"].shape[0]
        idx = torch.full((n,), -1, dtype=torch.long)
        idx[keeps[i]] = torch.arange(len(keeps[i]))
        new_index.append(idx)
    for i in (0, 1):
        other = new_index[1 - i]
        for base in ("keypoints", "scores", "descriptors", "teacher_logp", *SHAPE_FIELDS):
            if f"{base}{i}" in item:
                out[f"{base}{i}"] = item[f"{base}{i}"][keeps[i]]
        gt = item[f"gt_matches{i}"][keeps[i]]
        # a partner that is dropped leaves its keypoint unmatched; an ignored one (-2) stays ignored
        out[f"gt_matches{i}"] = _reindex(gt, other)
        if f"teacher_idx{i}" in item:
            out[f"teacher_idx{i}"] = _reindex(item[f"teacher_idx{i}"][keeps[i]], other)
    return out


def kept_count(total: int, fraction: float, multiple: int = 1) -> int:
    """How many of `total` keypoints a kept `fraction` leaves: the nearest multiple of `multiple`, within
    [min(multiple, total), total] (1 <= count). Whole multiples keep the batch shapes few: oneDNN compiles a kernel
    for every new GEMM shape, and with a count drawn from [0.7, 1] x 512 bf16 training ran 20 % slower than fp32."""
    k = max(1, round(total * fraction))
    if multiple > 1:
        k = min(total, max(multiple, round(k / multiple) * multiple))
    return k


def _random_subset(n: int, k: int, generator: torch.Generator) -> torch.Tensor:
    return torch.randperm(n, generator=generator)[:k].sort().values


def augment_pairs(items: list[dict], conf: dict, generator: torch.Generator) -> list[dict]:
    """A batch's pair items, each transformed as `conf` says (see the module docstring). Items of one batch must
    have equal keypoint counts per side (collate stacks them); the kept counts are drawn once per batch."""
    if not conf.get("enabled"):
        return items
    out = []
    for item in items:
        if torch.rand((), generator=generator) < conf["swap"]:
            item = swap_images(item)
        if torch.rand((), generator=generator) < conf["flip"]:
            item = flip_images(item)
        if conf["descriptor_noise"] > 0:
            strength = conf["descriptor_noise"] * float(torch.rand((), generator=generator))
            item = noise_descriptors(item, strength, generator)
        out.append(item)
    lo, hi = conf["keep_keypoints"]
    if hi < 1.0 or lo < 1.0:
        M, N = out[0]["keypoints0"].shape[0], out[0]["keypoints1"].shape[0]
        fractions = lo + (hi - lo) * torch.rand(2, generator=generator)
        m, n = kept_count(M, float(fractions[0]), conf["keep_multiple"]), kept_count(N, float(fractions[1]), conf["keep_multiple"])
        out = [subset_keypoints(it, _random_subset(it["keypoints0"].shape[0], m, generator),
                                _random_subset(it["keypoints1"].shape[0], n, generator)) for it in out]
    return out


def swap_pair_file(src, dst) -> int:
    """Write a copy of pair file `src` with image 0 and image 1 exchanged in every pair (H_0to1 / T_0to1
    inverted, per-image datasets and attributes exchanged): the same pairs in the other order, for checking that a
    matcher does not depend on which image comes first. Returns the number of pairs."""
    open_pairs(src).close()  # a clear error for a missing or foreign file
    if Path(dst).exists():
        raise ValueError(f"{dst} exists: give a new file name (nothing is overwritten)")
    shutil.copyfile(src, dst)
    with h5py.File(dst, "r+") as f:
        for key in f["pairs"]:
            g = f["pairs"][key]
            for name in [n for n in g if _side_name(n) and n.endswith("0")]:
                other = _side_name(name)
                g.move(name, "_swap")
                g.move(other, name)
                g.move("_swap", other)
            for name in ("H_0to1", "T_0to1"):
                if name in g:
                    g[name][...] = np.linalg.inv(np.asarray(g[name]))
            attrs = {n: g.attrs[n] for n in g.attrs if _side_name(n)}
            for n, v in attrs.items():
                g.attrs[_side_name(n)] = v
        return len(f["pairs"])
