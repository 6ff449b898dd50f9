"""Keypoint normalisation, the wave position encoder (ParaFormer / Wave-MLP style, DESIGN.md 1-2) and the optional
rotary encoding of relative positions in self-attention (LightGlue's; not in the paper, `model.rotary`)."""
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


class RotaryPositions(nn.Module):
    """LightGlue's learnable Fourier rotary encoding: per keypoint the angles phi = W_r p (W_r [D/2, 2], learnt),
    applied to queries and keys of self-attention so that q_i . k_j depends on p_i - p_j, the relative position
    within the image, which the absolute wave encoding can only express through the descriptors it modulates."""

    def __init__(self, head_dim: int, init_std: float):
        super().__init__()
        if head_dim % 2:
            raise ValueError(f"rotary encoding needs an even head dimension, not {head_dim}")
        self.Wr = nn.Linear(2, head_dim // 2, bias=False)
        nn.init.normal_(self.Wr.weight, std=init_std)

    def forward(self, kpts_norm: torch.Tensor, extra_tokens: int) -> tuple[torch.Tensor, torch.Tensor]:
        """kpts_norm [B, M, 2] -> (cos, sin) [B, 1, M + extra_tokens, D], each angle repeated for its pair of
        channels; the extra (group) tokens get angle 0 (no rotation: they have no position)."""
        phi = self.Wr(kpts_norm)
        phi = torch.cat([phi, phi.new_zeros(phi.shape[0], extra_tokens, phi.shape[2])], 1)
        phi = phi.repeat_interleave(2, dim=-1)[:, None]
        return phi.cos(), phi.sin()


def apply_rotary(t: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """Rotate each channel pair (t_2i, t_2i+1) of t [B, H, N, D] by its angle: rope = (cos, sin) [B, 1, N, D]."""
    cos, sin = (r.to(t.dtype) for r in rope)
    pairs = t.unflatten(-1, (-1, 2))
    rotated_half = torch.stack([-pairs[..., 1], pairs[..., 0]], -1).flatten(-2)
    return t * cos + rotated_half * sin
