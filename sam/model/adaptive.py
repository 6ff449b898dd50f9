"""Adaptive depth and width at inference (LightGlue's, Lindenberger et al. ICCV 2023; not in the paper).

After every layer but the last, a token-confidence head says per keypoint how sure the network already is of its
final assignment, and a matchability head how likely the keypoint is to be matched at all:
- depth: once more than `depth_confidence` of the valid keypoints of the pair are confident, the remaining layers are
  skipped and SAM's head (token grouping, multi-level score, optimal transport) runs on the tokens as they are;
- width: a keypoint that is confident and whose matchability is below 1 - `width_confidence` leaves the layers
  (cut out for one pair, as in LightGlue; masked in a batch): it is no longer attended to, and it is left unmatched.
Both heads are LightGlue-ALIKED's own (`sam.model.lightglue_start` copies them), so they only fit a SAM whose
transformer is LightGlue's, unless they are trained with it (`deep_supervision` with `adaptive_heads`:
sam.model.losses.token_confidence_loss, matchability_loss). README "Adaptive inference" has the measured speed and the
matches it costs.
"""
from __future__ import annotations

import math

import torch
from torch import nn


def confidence_threshold(layer: int, n_layers: int) -> float:
    """LightGlue's per-layer confidence threshold: 0.9 after the first layer, falling towards 0.8."""
    return min(max(0.8 + 0.1 * math.exp(-4.0 * layer / n_layers), 0.0), 1.0)


def should_stop(conf0: torch.Tensor, conf1: torch.Tensor, threshold: float, depth_confidence: float,
                valid0: torch.Tensor | None = None, valid1: torch.Tensor | None = None) -> bool:
    """conf0 [B, M], conf1 [B, N] token confidences, valid masks [B, M] / [B, N] (True = real keypoint) -> whether
    more than `depth_confidence` of all valid keypoints of the batch are confident (> threshold)."""
    confident = torch.cat([conf0 > threshold, conf1 > threshold], 1)
    if valid0 is None and valid1 is None:
        return bool(confident.float().mean() > depth_confidence) if confident.numel() else True
    valid = torch.cat([torch.ones_like(conf0, dtype=torch.bool) if valid0 is None else valid0,
                       torch.ones_like(conf1, dtype=torch.bool) if valid1 is None else valid1], 1)
    total = valid.sum()
    return bool((confident & valid).sum() > depth_confidence * total) if total else True


def points_to_keep(confidence: torch.Tensor, matchability: torch.Tensor, threshold: float,
                   width_confidence: float) -> torch.Tensor:
    """[B, M] each -> [B, M] bool: keep a keypoint unless it is confident and unlikely to match."""
    return (matchability > 1 - width_confidence) | (confidence <= threshold)


class AdaptiveHeads(nn.Module):
    """One token-confidence and one matchability head (Linear C -> 1, sigmoid) after each layer but the last."""

    def __init__(self, dim: int, n_layers: int):
        super().__init__()
        self.token_confidence = nn.ModuleList([nn.Linear(dim, 1) for _ in range(n_layers - 1)])
        self.matchability = nn.ModuleList([nn.Linear(dim, 1) for _ in range(n_layers - 1)])

    def confidence_logits(self, layer: int, f: torch.Tensor) -> torch.Tensor:
        """f [B, M, C] image tokens after `layer` -> [B, M] logits."""
        return self.token_confidence[layer](f).float().squeeze(-1)

    def matchable_logits(self, layer: int, f: torch.Tensor) -> torch.Tensor:
        """f [B, M, C] image tokens after `layer` -> [B, M] logits."""
        return self.matchability[layer](f).float().squeeze(-1)

    def confidence(self, layer: int, f: torch.Tensor) -> torch.Tensor:
        """f [B, M, C] image tokens after `layer` -> [B, M] in (0, 1)."""
        return torch.sigmoid(self.confidence_logits(layer, f))

    def matchable(self, layer: int, f: torch.Tensor) -> torch.Tensor:
        """f [B, M, C] image tokens after `layer` -> [B, M] in (0, 1)."""
        return torch.sigmoid(self.matchable_logits(layer, f))


class ActiveTokens:
    """The image tokens of one image still in the layers (width pruning). One pair (batch 1): pruned tokens are cut
    out of the layers, which is where the time goes, and keep the features they left with. A batch: pruned tokens
    are masked instead (no longer attended to, left out of grouping and the assignment), so that a pair gets the
    same matches in a batch as alone, up to float rounding."""

    def __init__(self, x: torch.Tensor, num_points: int):
        B = x.shape[0]
        self.cut = B == 1
        self.index = torch.arange(num_points, device=x.device)
        self.features = x[:, :num_points].clone() if self.cut else None
        self.kept = torch.ones(B, num_points, dtype=torch.bool, device=x.device)

    def prune(self, x: torch.Tensor, keep: torch.Tensor, mask, rope):
        """x [B, m + k, C] tokens (m active image tokens, k group tokens), keep [B, m] bool -> (tokens, token mask
        [B, m' + k], rope (cos, sin) [B, 1, m' + k, D]) without the pruned ones."""
        m = len(self.index)
        if not self.cut:
            self.kept &= keep
            tokens = torch.cat([keep, keep.new_ones(keep.shape[0], x.shape[1] - m)], 1)
            return x, tokens if mask is None else mask & tokens, rope
        keep = keep[0]
        self.features[:, self.index] = x[:, :m]
        rows = torch.cat([keep.nonzero()[:, 0], torch.arange(m, x.shape[1], device=x.device)])
        self.index = self.index[keep]
        self.kept[:] = False
        self.kept[:, self.index] = True
        cut_rope = None if rope is None else tuple(r.index_select(2, rows) for r in rope)
        return x.index_select(1, rows), None if mask is None else mask.index_select(1, rows), cut_rope

    def active(self, x: torch.Tensor) -> torch.Tensor:
        """The active image tokens of x [B, m + k, C]: [B, m, C]."""
        return x[:, :len(self.index)]

    def finish(self, x: torch.Tensor):
        """x [B, m + k, C] after the last layer run -> (image tokens [B, M, C], group tokens [B, k, C], kept [B, M])."""
        m = len(self.index)
        if self.cut:
            self.features[:, self.index] = x[:, :m]
            return self.features, x[:, m:], self.kept
        return x[:, :m], x[:, m:], self.kept
