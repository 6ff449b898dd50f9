"""Multi-level feature attention (paper Eq. 4-5): self- and cross-attention on [image tokens; group tokens].

The cross-attention similarity S = Q0 K1^T / sqrt(d) is computed once and used both ways:
softmax(S) V1 for image 0 and softmax(S^T) V0 for image 1.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .encoding import mlp


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """[B, N, C] -> [B, H, N, C/H]"""
    B, N, C = x.shape
    return x.view(B, N, heads, C // heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    """[B, H, N, D] -> [B, N, H*D]"""
    B, H, N, D = x.shape
    return x.transpose(1, 2).reshape(B, N, H * D)


def masked_softmax(sim: torch.Tensor, key_mask: torch.Tensor | None, dim: int) -> torch.Tensor:
    """Softmax along `dim` with invalid keys (key_mask False) excluded. At least one key is always
    valid here (group tokens are never masked), so no row is all -inf."""
    if key_mask is not None:
        sim = sim.masked_fill(~key_mask, float("-inf"))
    return sim.softmax(dim)


def shared_cross_attention(q0, k0, v0, q1, k1, v1, mask0=None, mask1=None):
    """Cross-attention both ways from one similarity matrix.

    q/k/v [B, H, M', D] and [B, H, N', D]; masks [B, M'] / [B, N'] (True = valid) -> ([B,H,M',D], [B,H,N',D]).
    """
    scale = q0.shape[-1] ** -0.5
    sim = torch.einsum("bhmd,bhnd->bhmn", q0 * scale, k1)
    m1 = mask1[:, None, None, :] if mask1 is not None else None
    m0 = mask0[:, None, :, None] if mask0 is not None else None
    attn01 = masked_softmax(sim, m1, -1)
    attn10 = masked_softmax(sim, m0, -2)
    return attn01 @ v1, attn10.transpose(-1, -2) @ v0


def self_attention(q, k, v, mask=None):
    """Scaled dot-product self-attention with padded keys masked. [B, H, N, D] -> [B, H, N, D]."""
    attn_mask = mask[:, None, None, :] if mask is not None else None
    return F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)


class MultiLevelAttentionLayer(nn.Module):
    """One layer: x <- x + MLP([x | SA | CA]) for both images (MLP_s and MLP_t, separate by default)."""

    def __init__(self, dim: int, num_heads: int, separate_mlps: bool = True):
        super().__init__()
        self.heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out_self = nn.Linear(dim, dim)
        self.out_cross = nn.Linear(dim, dim)
        self.mlp0 = mlp([3 * dim, 2 * dim, dim], norm="ln")
        self.mlp1 = mlp([3 * dim, 2 * dim, dim], norm="ln") if separate_mlps else self.mlp0

    def _qkv(self, x):
        return [split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1)]

    def forward(self, x0, x1, mask0=None, mask1=None):
        """x0 [B, M', C], x1 [B, N', C] (image + group tokens); masks [B, M'], [B, N'] -> updated x0, x1."""
        q0, k0, v0 = self._qkv(x0)
        q1, k1, v1 = self._qkv(x1)
        sa0 = merge_heads(self_attention(q0, k0, v0, mask0))
        sa1 = merge_heads(self_attention(q1, k1, v1, mask1))
        ca0, ca1 = shared_cross_attention(q0, k0, v0, q1, k1, v1, mask0, mask1)
        ca0, ca1 = merge_heads(ca0), merge_heads(ca1)
        x0 = x0 + self.mlp0(torch.cat([x0, self.out_self(sa0), self.out_cross(ca0)], -1))
        x1 = x1 + self.mlp1(torch.cat([x1, self.out_self(sa1), self.out_cross(ca1)], -1))
        return x0, x1
