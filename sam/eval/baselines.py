"""Matchers under evaluation, all behind one callable: the nearest-neighbour baselines on the same
descriptors, the pretrained peers (LightGlue on ALIKED, LighterGlue on XFeat; `sam.peers`) and SAM (with
or without the group-level score). Keypoints, RANSAC and metrics are shared
by the evaluations, so only the matcher differs between rows of a table.

A matcher takes the model input {"image0": {...}, "image1": {...}} (keypoints [B, M, 2],
descriptors [B, M, D], scores [B, M], image_size [B, 2], optional mask [B, M]) and returns
{"matches0": [B, M] long (-1 unmatched), "matching_scores0": [B, M] float} on the CPU.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

MATCHER_NAMES = ("sam", "sam-nogroup", "nn", "nn-mutual", "nn-ratio", "lightglue", "lightglue-full", "xfeat-lighterglue")
# peer name -> (sam.peers name, adaptive depth and width as the package ships them)
PEER_MATCHERS = {"lightglue": ("lightglue", True), "lightglue-full": ("lightglue", False),
                 "xfeat-lighterglue": ("xfeat-lighterglue", True)}
NN_MATCHERS = {"nn": (False, None), "nn-mutual": (True, None), "nn-ratio": (True, 0.8)}  # (mutual, ratio)


def descriptor_distances(desc0: torch.Tensor, desc1: torch.Tensor) -> torch.Tensor:
    """L2 distances [..., M, N] between descriptors [..., M, D] and [..., N, D]."""
    sq = (desc0 * desc0).sum(-1)[..., :, None] + (desc1 * desc1).sum(-1)[..., None, :] - 2 * desc0 @ desc1.transpose(-1, -2)
    return sq.clamp(min=0).sqrt()


def nearest_neighbour_match(desc0, desc1, mutual: bool = False, ratio: float | None = None, mask0=None, mask1=None):
    """Nearest-neighbour matching on L2 descriptor distance.

    desc0 [M, D] or [B, M, D], desc1 [N, D] or [B, N, D] (numpy or torch); mask0/1 [B, M] / [B, N] bool
    (True = real keypoint). mutual: keep i -> j only if i is also j's nearest neighbour. ratio: Lowe's
    test, keep i -> j only if d(i, j) < ratio * d(i, second nearest) (with one candidate it passes).
    Returns (matches0 [..., M] int64, -1 unmatched; scores0 [..., M], the cosine similarity of the match,
    0 where unmatched), numpy if the input was numpy.
    """
    as_numpy = isinstance(desc0, np.ndarray)
    d0 = torch.as_tensor(np.asarray(desc0) if as_numpy else desc0).float()
    d1 = torch.as_tensor(np.asarray(desc1) if as_numpy else desc1).float()
    single = d0.ndim == 2
    if single:
        d0, d1 = d0[None], d1[None]
    B, M, N = d0.shape[0], d0.shape[1], d1.shape[1]
    matches0 = torch.full((B, M), -1, dtype=torch.long)
    scores0 = torch.zeros(B, M)
    if M and N:
        dist = descriptor_distances(d0, d1)
        if mask0 is not None:
            dist = dist.masked_fill(~torch.as_tensor(mask0, dtype=torch.bool)[:, :, None], float("inf"))
        if mask1 is not None:
            dist = dist.masked_fill(~torch.as_tensor(mask1, dtype=torch.bool)[:, None, :], float("inf"))
        best, nn01 = dist.min(2)
        valid = torch.isfinite(best)
        if mutual:
            nn10 = dist.argmin(1)
            valid &= nn10.gather(1, nn01) == torch.arange(M)[None]
        if ratio is not None and N > 1:
            two = dist.topk(2, dim=2, largest=False).values
            valid &= two[..., 0] < ratio * two[..., 1]
        matches0 = torch.where(valid, nn01, matches0)
        cos = torch.nn.functional.normalize(d0, dim=-1) @ torch.nn.functional.normalize(d1, dim=-1).transpose(1, 2)
        scores0 = torch.where(valid, cos.gather(2, nn01[..., None])[..., 0], scores0)
    if single:
        matches0, scores0 = matches0[0], scores0[0]
    if as_numpy:
        return matches0.numpy(), scores0.numpy()
    return matches0, scores0


def nn_matcher(mutual: bool, ratio: float | None) -> Callable[[dict], dict]:
    def match(data: dict) -> dict:
        a, b = data["image0"], data["image1"]
        m0, s0 = nearest_neighbour_match(a["descriptors"].cpu(), b["descriptors"].cpu(), mutual, ratio,
                                         a.get("mask"), b.get("mask"))
        return {"matches0": m0, "matching_scores0": s0}

    return match


def sam_matcher(model, device="cpu") -> Callable[[dict], dict]:
    def match(data: dict) -> dict:
        inputs = {i: {k: v.to(device) for k, v in data[i].items()} for i in ("image0", "image1")}
        with torch.inference_mode():
            out = model(inputs)
        return {"matches0": out["matches0"].cpu(), "matching_scores0": out["matching_scores0"].float().cpu()}

    return match


@dataclass
class EvalMatcher:
    """A named matcher: `matcher(data) -> {"matches0", "matching_scores0"}` (see the module docstring)."""

    name: str
    fn: Callable[[dict], dict]
    input_dim: int | None = None      # descriptor size the matcher needs (None: any)
    features: str | None = None       # features the weights were trained on (None: any)
    info: dict = field(default_factory=dict)

    def __call__(self, data: dict) -> dict:
        return self.fn(data)


def build_matcher(name: str, weights=None, device: str = "cpu", match_threshold: float | None = None,
                  sinkhorn_iterations: int | None = None, ratio: float = 0.8) -> EvalMatcher:
    """The matcher called `name` (one of MATCHER_NAMES).

    sam: SAM weights (default: the shipped DEFAULT_WEIGHTS). sam-nogroup: weights trained with
    model.group_score false (required). nn / nn-mutual / nn-ratio (mutual + Lowe ratio `ratio`):
    no weights. lightglue (adaptive, as shipped) / lightglue-full (every layer, no pruning) on ALIKED,
    xfeat-lighterglue on XFeat: the pretrained weights of the registry wheels (`match_threshold` sets
    their filter threshold)."""
    from ..io.weights import file_sha256, weights_path
    from ..model import load_sam

    if name not in MATCHER_NAMES:
        raise ValueError(f"unknown matcher '{name}': choose one of {', '.join(MATCHER_NAMES)}")
    if name in NN_MATCHERS:
        if weights is not None:
            raise ValueError(f"matcher '{name}' takes no weights: --weights is for sam and sam-nogroup")
        mutual, r = NN_MATCHERS[name]
        if name == "nn-ratio":
            r = ratio
        return EvalMatcher(name, nn_matcher(mutual, r), info={"mutual": mutual, "ratio": r})
    if name in PEER_MATCHERS:
        from ..peers import PEERS, LightGlueMatcher, load_lightglue

        if weights is not None:
            raise ValueError(f"matcher '{name}' uses its pretrained weights: --weights is for sam and sam-nogroup")
        peer, adaptive = PEER_MATCHERS[name]
        model = load_lightglue(peer, adaptive, match_threshold, device)
        features = PEERS[peer][4]
        info = {"peer": peer, "adaptive": adaptive, "filter_threshold": model.conf.filter_threshold,
                "params": sum(p.numel() for p in model.parameters())}
        return EvalMatcher(name, LightGlueMatcher(model), model.conf.input_dim, features, info)
    if name == "sam-nogroup" and weights is None:
        raise ValueError("matcher 'sam-nogroup' needs --weights: a model trained with model.group_score=false "
                         "(e.g. the ablation's no_group_score/model.safetensors)")
    path = weights_path(weights)
    model, meta = load_sam(path, device, match_threshold=match_threshold, sinkhorn_iterations=sinkhorn_iterations)
    group_score = bool(model.conf["group_score"])
    if name == "sam-nogroup" and group_score:
        raise ValueError(f"{path} has group_score true: it is a full SAM model, use --matcher sam "
                         "(sam-nogroup needs weights trained with model.group_score=false)")
    features = meta["features"]
    info = {"weights": str(path), "weights_sha256": file_sha256(path), "group_score": group_score, "match_threshold": model.conf["match_threshold"],
            "sinkhorn_iterations": model.conf["sinkhorn_iterations"],
            "params": sum(p.numel() for p in model.parameters())}
    return EvalMatcher(name, sam_matcher(model, device), model.conf["input_dim"], features, info)
