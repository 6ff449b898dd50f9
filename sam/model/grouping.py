"""Group tokens: selection from image tokens (paper Eq. 3) and the token grouping module (Eq. 6-8).

Group 0 is the "overlap" group and group 1 the "non-overlap" group: selection sorts by score, and the
group loss supervises that order.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .attention import merge_heads, split_heads
from .encoding import mlp

GROUP_TOKEN_MODES = ("selection", "random", "learnable")


class GroupTokenSelection(nn.Module):
    """k group tokens per image.

    selection: s = Linear(f); idx = top-k(s) sorted by score; g = f[idx] * sigmoid(s[idx]) (the gate
    lets the score layer learn end to end). random: k random image tokens, no gate (ablation).
    learnable: k free parameters shared by all images (ablation).
    """

    def __init__(self, dim: int, num_groups: int, mode: str = "selection"):
        super().__init__()
        if mode not in GROUP_TOKEN_MODES:
            raise ValueError(f"group_token must be one of {GROUP_TOKEN_MODES}, not {mode!r}")
        self.mode, self.k = mode, num_groups
        if mode == "selection":
            self.score = nn.Linear(dim, 1)
        elif mode == "learnable":
            self.tokens = nn.Parameter(torch.randn(num_groups, dim) * dim**-0.5)

    def forward(self, f: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """f [B, M, C], mask [B, M] (True = valid) -> g [B, k, C]."""
        B, M, C = f.shape
        if self.mode == "learnable":
            return self.tokens[None].expand(B, -1, -1)
        if self.mode == "selection":
            s = self.score(f).squeeze(-1)
        elif self.training:
            s = torch.rand(B, M, device=f.device)
        else:  # deterministic in eval: a fixed draw
            gen = torch.Generator(device="cpu").manual_seed(0)
            s = torch.rand(B, M, generator=gen).to(f.device)
        if mask is not None:
            s = s.masked_fill(~mask, -1e4)  # padded tokens are picked only when too few valid ones exist
        if M < self.k:  # fewer keypoints than groups: zero tokens with a closed gate fill the gap
            f = torch.cat([f, f.new_zeros(B, self.k - M, C)], 1)
            s = torch.cat([s, s.new_full((B, self.k - M), -1e4)], 1)
        top, idx = s.topk(self.k, dim=1, sorted=True)
        g = f.gather(1, idx[..., None].expand(-1, -1, C))
        if self.mode == "selection":
            return g * torch.sigmoid(top)[..., None]
        return g * (top > -1e3).to(g)[..., None]


def gumbel_like(x: torch.Tensor) -> torch.Tensor:
    """i.i.d. Gumbel(0, 1) samples."""
    u = torch.rand_like(x).clamp_(1e-10, 1 - 1e-7)
    return -torch.log(-torch.log(u))


class TokenGrouping(nn.Module):
    """Spatial MLP -> pre-attention -> Gumbel-softmax assign-attention -> channel MLP (GroupViT order).

    The assignment is a softmax over groups (each image token picks one group). With `hard`, the
    straight-through trick A_hat = onehot(argmax A) + A - sg(A) gives one-hot values with soft gradients.
    """

    def __init__(self, dim: int, num_groups: int, num_heads: int, pre_attention=True, spatial_mlp=True,
                 channel_mlp=True, hard=True, tau=1.0):
        super().__init__()
        self.heads, self.hard, self.tau = num_heads, hard, tau
        self.norm_x = nn.LayerNorm(dim)
        self.norm_g = nn.LayerNorm(dim)
        self.spatial = mlp([num_groups, num_groups, num_groups]) if spatial_mlp else None
        if pre_attention:
            self.pre_q, self.pre_kv, self.pre_out = nn.Linear(dim, dim), nn.Linear(dim, 2 * dim), nn.Linear(dim, dim)
            self.norm_pre = nn.LayerNorm(dim)
        self.pre_attention = pre_attention
        self.assign_q, self.assign_k = nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.assign_v, self.assign_out = nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.channel = mlp([dim, 4 * dim, dim]) if channel_mlp else None
        self.norm_channel = nn.LayerNorm(dim) if channel_mlp else None

    def _pre_attend(self, g, fn, mask):
        q = split_heads(self.pre_q(self.norm_pre(g)), self.heads)
        k, v = [split_heads(t, self.heads) for t in self.pre_kv(fn).chunk(2, -1)]
        attn_mask = mask[:, None, None, :] if mask is not None else None
        if fn.shape[1] == 0:
            return g
        if attn_mask is not None:  # a pair with no valid token: attend to nothing, keep g
            any_valid = mask.any(1)[:, None, None, None]
            attn_mask = attn_mask | ~any_valid
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask) * any_valid
        else:
            out = F.scaled_dot_product_attention(q, k, v)
        return g + self.pre_out(merge_heads(out))

    def forward(self, f: torch.Tensor, g: torch.Tensor, mask: torch.Tensor | None = None):
        """f [B, M, C] image tokens, g [B, k, C] group tokens, mask [B, M].

        Returns new group tokens [B, k, C], assignment probabilities A (noise-free) [B, M, k] and their
        log [B, M, k], and the hard assignment used for the update [B, M, k].
        """
        if self.spatial is not None:
            g = g + self.spatial(self.norm_g(g).transpose(1, 2)).transpose(1, 2)
        fn = self.norm_x(f)
        if self.pre_attention:
            g = self._pre_attend(g, fn, mask)
        logits = torch.einsum("bkc,bmc->bkm", self.assign_q(g), self.assign_k(fn)) * g.shape[-1] ** -0.5
        log_probs = logits.log_softmax(1)
        if self.training:
            soft = ((logits + gumbel_like(logits)) / self.tau).softmax(1)
        else:
            soft = log_probs.exp()
        if self.hard:
            onehot = F.one_hot(soft.argmax(1), g.shape[1]).transpose(1, 2).to(soft)
            assign = onehot + soft - soft.detach()
        else:
            assign = soft
        if mask is not None:
            assign = assign * mask[:, None, :].to(assign)
        # Mean of the assigned tokens, +1 in the denominator as GroupViT (stable for empty groups).
        pooled = (assign @ self.assign_v(fn)) / (assign.sum(-1, keepdim=True) + 1.0)
        g = g + self.assign_out(pooled)
        if self.channel is not None:
            g = g + self.channel(self.norm_channel(g))
        return g, log_probs.exp().transpose(1, 2), log_probs.transpose(1, 2), assign.transpose(1, 2)
