"""Log-space Sinkhorn with one learnable dustbin score and SuperGlue's marginals (DESIGN.md 7)."""
from __future__ import annotations

import torch

NEG = -1e9  # "impossible" in log space; finite so that padded rows never produce NaN


def log_optimal_transport(scores: torch.Tensor, dustbin: torch.Tensor, iters: int,
                          mask0: torch.Tensor | None = None, mask1: torch.Tensor | None = None,
                          tol: float = 0.0) -> torch.Tensor:
    """Partial assignment log P [B, M+1, N+1] from scores [B, M, N].

    Each real point carries mass 1/(m+n); image 0's dustbin row n/(m+n) and image 1's dustbin column
    m/(m+n), with m, n the valid counts per pair (padded points carry none). The result is scaled by
    (m+n) so that the real rows and columns sum to 1. With tol > 0 the iterations stop early once the
    row marginals are met to within tol (checked every 10 iterations).
    """
    B, M, N = scores.shape
    dev, dt = scores.device, scores.dtype
    mask0 = torch.ones(B, M, dtype=torch.bool, device=dev) if mask0 is None else mask0
    mask1 = torch.ones(B, N, dtype=torch.bool, device=dev) if mask1 is None else mask1
    m = mask0.sum(1).to(dt)
    n = mask1.sum(1).to(dt)
    bin_ = dustbin.to(dt).expand(B)
    couplings = torch.cat([
        torch.cat([scores, bin_[:, None, None].expand(B, M, 1)], -1),
        torch.cat([bin_[:, None, None].expand(B, 1, N), bin_[:, None, None]], -1),
    ], 1)
    valid = torch.cat([mask0, mask0.new_ones(B, 1)], 1)[:, :, None] & torch.cat([mask1, mask1.new_ones(B, 1)], 1)[:, None, :]
    couplings = couplings.masked_fill(~valid, NEG)

    norm = torch.where(m + n > 0, -torch.log((m + n).clamp(min=1)), torch.zeros_like(m))
    log_mu = torch.cat([norm[:, None].expand(B, M), (torch.log(n.clamp(min=1e-9)) + norm)[:, None]], 1)
    log_nu = torch.cat([norm[:, None].expand(B, N), (torch.log(m.clamp(min=1e-9)) + norm)[:, None]], 1)
    log_mu = log_mu.masked_fill(~torch.cat([mask0, mask0.new_ones(B, 1)], 1), NEG)
    log_nu = log_nu.masked_fill(~torch.cat([mask1, mask1.new_ones(B, 1)], 1), NEG)

    u = torch.zeros_like(log_mu)
    v = torch.zeros_like(log_nu)
    for it in range(iters):
        u = log_mu - torch.logsumexp(couplings + v[:, None, :], dim=2)
        v = log_nu - torch.logsumexp(couplings + u[:, :, None], dim=1)
        if tol > 0 and it % 10 == 9:
            # Columns are exact right after the v update; the rows tell how far from converged we are.
            row = torch.logsumexp(couplings + u[:, :, None] + v[:, None, :], dim=2)
            if (row.exp() - log_mu.exp()).abs().sum(1).max() < tol:
                break
    Z = couplings + u[:, :, None] + v[:, None, :] - norm[:, None, None]
    return Z
