"""Keypoint normalisation and the wave position encoder (ParaFormer / Wave-MLP style, DESIGN.md 1-2)."""
from __future__ import annotations

import torch
from torch import nn


def normalize_keypoints(kpts: torch.Tensor, image_size: torch.Tensor, factor: float = 0.7) -> torch.Tensor:
    """SuperGlue normalisation: (kpts - [W/2, H/2]) / (factor * max(W, H)).

    kpts [B, M, 2] pixels, image_size [B, 2] (W, H) -> [B, M, 2].
    """
    size = image_size.to(kpts)
    center = size / 2
    scale = size.max(-1).values * factor
    return (kpts - center[:, None, :]) / scale[:, None, None]


def mlp(dims: list[int], norm: str | None = None, act=nn.GELU) -> nn.Sequential:
    """Linear layers with `norm` ('bn' or 'ln') and `act` between them, none after the last."""
    layers = []
    for i in range(1, len(dims)):
        layers.append(nn.Linear(dims[i - 1], dims[i]))
        if i < len(dims) - 1:
            if norm == "bn":
                layers.append(_PointBatchNorm(dims[i]))
            elif norm == "ln":
                layers.append(nn.LayerNorm(dims[i]))
            layers.append(act())
    return nn.Sequential(*layers)


class _PointBatchNorm(nn.BatchNorm1d):
    """BatchNorm over points of a [B, M, C] tensor (channels last). With a mask [B, M] (True = real point)
    the batch statistics (and the running ones) come from the real points only, so padding is as if absent."""

    def _running(self, flat):
        return nn.functional.batch_norm(flat, self.running_mean, self.running_var, self.weight, self.bias,
                                        False, 0.0, self.eps)

    def forward(self, x, mask=None):
        shape = x.shape
        flat = x.reshape(-1, shape[-1])
        if not self.training:
            return super().forward(flat).reshape(shape)
        if mask is None or bool(mask.all()):
            if flat.shape[0] < 2:  # batch statistics need two points: use the running ones
                return self._running(flat).reshape(shape)
            return super().forward(flat).reshape(shape)
        keep = mask.reshape(-1)
        out = self._running(flat)  # padded points: finite values that nothing downstream reads
        if int(keep.sum()) >= 2:
            out = out.index_put((keep,), super().forward(flat[keep]))
        return out.reshape(shape)


class WavePositionEncoder(nn.Module):
    """d' = d + MLP_m([A cos(theta) | A sin(theta)]) with amplitude A = MLP_a(d), phase theta = MLP_p(p).

    The phase comes from the position p = (x, y, score); the amplitude from the descriptor itself,
    so position modulates each descriptor like a wave (Wave-MLP).
    """

    def __init__(self, dim: int):
        super().__init__()
        self.amplitude = mlp([dim, 4 * dim, dim])
        self.phase = mlp([3, dim // 2, dim], norm="bn", act=nn.ReLU)
        self.merge = mlp([2 * dim, 4 * dim, dim])

    def forward(self, desc: torch.Tensor, kpts_norm: torch.Tensor, scores: torch.Tensor, mask=None) -> torch.Tensor:
        """desc [B, M, C], kpts_norm [B, M, 2], scores [B, M], mask [B, M] (optional) -> image tokens [B, M, C]."""
        amp = self.amplitude(desc)
        theta = torch.cat([kpts_norm, scores[..., None]], -1)
        for layer in self.phase:
            theta = layer(theta, mask) if isinstance(layer, _PointBatchNorm) else layer(theta)
        return desc + self.merge(torch.cat([amp * torch.cos(theta), amp * torch.sin(theta)], -1))
