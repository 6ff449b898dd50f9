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

    def __init__(self, dim: int, shape_dim: int = 0):
        super().__init__()
        self.amplitude = mlp([dim, 4 * dim, dim])
        self.phase = mlp([3, dim // 2, dim], norm="bn", act=nn.ReLU)
        self.merge = mlp([2 * dim, 4 * dim, dim])
        # keypoint shape (sam.model.encoding.keypoint_shape) into the phase's first layer; zero at the start, so
        # weights trained without it load and start where they were (train.init_weights)
        self.scale_ori = _zero_linear(shape_dim, dim // 2) if shape_dim else None

    def forward(self, desc: torch.Tensor, kpts_norm: torch.Tensor, scores: torch.Tensor, mask=None,
                shape: torch.Tensor | None = None) -> torch.Tensor:
        """desc [B, M, C], kpts_norm [B, M, 2], scores [B, M], mask [B, M] (optional), shape [B, M, S] (with
        shape_dim S) -> image tokens [B, M, C]."""
        amp = self.amplitude(desc)
        theta = self.phase[0](torch.cat([kpts_norm, scores[..., None]], -1))
        if self.scale_ori is not None:
            theta = theta + self.scale_ori(shape)
        for layer in self.phase[1:]:
            theta = layer(theta, mask) if isinstance(layer, _PointBatchNorm) else layer(theta)
        return desc + self.merge(torch.cat([amp * torch.cos(theta), amp * torch.sin(theta)], -1))


def _zero_linear(inputs: int, outputs: int) -> nn.Linear:
    """A bias-free linear layer whose weights start at zero, made without drawing from the random generator (the
    other tensors of a model stay what the same seed gives without it)."""
    lin = torch.nn.utils.skip_init(nn.Linear, inputs, outputs, bias=False)
    nn.init.zeros_(lin.weight)
    return lin


SHAPE_DIM = 3


def keypoint_shape(scales: torch.Tensor, oris: torch.Tensor, image_size: torch.Tensor, factor: float = 0.7) -> torch.Tensor:
    """SIFT's keypoint size and orientation as model inputs [B, M, 3]: (log of the size over the keypoint
    normalisation's length, cos, sin of the orientation). scales [B, M] pixels, oris [B, M] radians,
    image_size [B, 2] (W, H). The log makes a zoom a shift; cos and sin keep 0 and 2 pi the same angle."""
    length = image_size.to(scales).max(-1).values[:, None] * factor
    log_scale = torch.log(scales.clamp(min=1e-3) / length)
    return torch.stack([log_scale, torch.cos(oris), torch.sin(oris)], -1)


class RotaryPositions(nn.Module):
    """LightGlue's learnable Fourier rotary encoding: per keypoint the angles phi = W_r p (W_r [D/2, 2], learnt),
    applied to queries and keys of self-attention so that q_i . k_j depends on p_i - p_j, the relative position
    within the image, which the absolute wave encoding can only express through the descriptors it modulates."""

    def __init__(self, head_dim: int, init_std: float, shape_dim: int = 0):
        super().__init__()
        if head_dim % 2:
            raise ValueError(f"rotary encoding needs an even head dimension, not {head_dim}")
        self.Wr = nn.Linear(2, head_dim // 2, bias=False)
        nn.init.normal_(self.Wr.weight, std=init_std)
        # + W_s shape (LightGlue's add_scale_ori for SIFT), zero at the start like the wave encoder's
        self.scale_ori = _zero_linear(shape_dim, head_dim // 2) if shape_dim else None

    def forward(self, kpts_norm: torch.Tensor, extra_tokens: int,
                shape: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """kpts_norm [B, M, 2], shape [B, M, S] (with shape_dim S) -> (cos, sin) [B, 1, M + extra_tokens, D], each
        angle repeated for its pair of channels; the extra (group) tokens get angle 0 (no rotation: no position)."""
        phi = self.Wr(kpts_norm)
        if self.scale_ori is not None:
            phi = phi + self.scale_ori(shape)
        phi = torch.cat([phi, phi.new_zeros(phi.shape[0], extra_tokens, phi.shape[2])], 1)
        phi = phi.repeat_interleave(2, dim=-1)[:, None]
        return phi.cos(), phi.sin()


def apply_rotary(t: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """Rotate each channel pair (t_2i, t_2i+1) of t [B, H, N, D] by its angle: rope = (cos, sin) [B, 1, N, D]."""
    cos, sin = (r.to(t.dtype) for r in rope)
    pairs = t.unflatten(-1, (-1, 2))
    rotated_half = torch.stack([-pairs[..., 1], pairs[..., 0]], -1).flatten(-2)
    return t * cos + rotated_half * sin
