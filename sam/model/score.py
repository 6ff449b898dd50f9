"""Multi-level score (paper Eq. 9-10): S = alpha S^f + beta A0 S^g A1^T."""
from __future__ import annotations

import torch


def point_scores(f0: torch.Tensor, f1: torch.Tensor) -> torch.Tensor:
    """S^f = <f0, f1> / sqrt(C): [B, M, C], [B, N, C] -> [B, M, N]."""
    return torch.einsum("bmc,bnc->bmn", f0, f1) * f0.shape[-1] ** -0.5


def group_scores(g0: torch.Tensor, g1: torch.Tensor, assign0: torch.Tensor, assign1: torch.Tensor) -> torch.Tensor:
    """Group-level score expanded to points: A0 S^g A1^T.

    g [B, k, C] group tokens; assign0 [B, M, k], assign1 [B, N, k] assignment probabilities -> [B, M, N].
    """
    sg = torch.einsum("bkc,blc->bkl", g0, g1) * g0.shape[-1] ** -0.5
    return assign0 @ sg @ assign1.transpose(1, 2)


def multi_level_scores(f0, f1, g0=None, g1=None, assign0=None, assign1=None, alpha=1.0, beta=1.0):
    """alpha S^f (+ beta S^g_hat when group tokens are given) -> [B, M, N]."""
    s = alpha * point_scores(f0, f1)
    if g0 is not None:
        s = s + beta * group_scores(g0, g1, assign0, assign1)
    return s
