"""Optimal transport with one learnable dustbin score and SuperGlue's marginals (DESIGN.md 7).

`log_optimal_transport` is the reference (log-space iterations). `exp_optimal_transport` runs the very same
iterates in the exp domain (two matrix-vector products per iteration instead of two log-sum-exps, one exp()
in all instead of two per iteration) for inference and training (it is differentiable: the gradients are the
reference's, tested), and falls back to the reference when fp32 cannot hold its scalings.
"""
from __future__ import annotations

import math

import torch

NEG = -1e9  # "impossible" in log space; finite so that padded rows never produce NaN
# exp path: exp() arguments are floored at EXP_FLOOR (e^-80 is still a normal fp32 number). Below about
# -87 CPU exp() takes an underflow slow path (~50x slower) and sums pick up denormals.
EXP_FLOOR = -80.0
# A floored entry of K weighs at most e^EXP_FLOOR * max(b) / min(K b) against its row (columns alike);
# past e^SPREAD the scalings are folded into the potentials and K is recomputed, so floored entries
# stay below N e^-50 (~1e-18 at N = 4096) of any row or column. After MAX_ABSORB foldings: reference.
SPREAD = 30.0
MAX_ABSORB = 10


def transport_problem(scores: torch.Tensor, dustbin: torch.Tensor, mask0=None, mask1=None):
    """Couplings [B, M+1, N+1] (scores plus dustbin row and column, NEG where padded), log marginals
    log_mu [B, M+1], log_nu [B, N+1], the normaliser -log(m+n) [B] and the valid row / column masks."""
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
    rows = torch.cat([mask0, mask0.new_ones(B, 1)], 1)
    cols = torch.cat([mask1, mask1.new_ones(B, 1)], 1)
    couplings = couplings.masked_fill(~(rows[:, :, None] & cols[:, None, :]), NEG)

    norm = torch.where(m + n > 0, -torch.log((m + n).clamp(min=1)), torch.zeros_like(m))
    log_mu = torch.cat([norm[:, None].expand(B, M), (torch.log(n.clamp(min=1e-9)) + norm)[:, None]], 1)
    log_nu = torch.cat([norm[:, None].expand(B, N), (torch.log(m.clamp(min=1e-9)) + norm)[:, None]], 1)
    log_mu = log_mu.masked_fill(~rows, NEG)
    log_nu = log_nu.masked_fill(~cols, NEG)
    return couplings, log_mu, log_nu, norm, rows, cols


def log_optimal_transport(scores: torch.Tensor, dustbin: torch.Tensor, iters: int,
                          mask0: torch.Tensor | None = None, mask1: torch.Tensor | None = None,
                          tol: float = 0.0) -> torch.Tensor:
    """Partial assignment log P [B, M+1, N+1] from scores [B, M, N].

    Each real point carries mass 1/(m+n); image 0's dustbin row n/(m+n) and image 1's dustbin column
    m/(m+n), with m, n the valid counts per pair (padded points carry none). The result is scaled by
    (m+n) so that the real rows and columns sum to 1. With tol > 0 the iterations stop early once the
    row marginals are met to within tol (L1 over a pair, checked every 10 iterations).
    """
    couplings, log_mu, log_nu, norm, _, _ = transport_problem(scores, dustbin, mask0, mask1)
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


def _logsumexp_floored(x: torch.Tensor, dim: int) -> torch.Tensor:
    """logsumexp with exp arguments floored at EXP_FLOOR below the maximum: each floored term adds
    at most e^-80 of the largest one, so the result moves by < (terms) e^-80 (relative)."""
    m = x.amax(dim, keepdim=True)
    return (x - m).clamp_(min=EXP_FLOOR).exp_().sum(dim).log_() + m.squeeze(dim)


def _matvec(K: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """K b for K [B, M, N], b [B, N] -> [B, M], as the row-vector product b K^T: for a batch of 8 planes of
    513 x 513, CPU bmm with a column vector takes 8x longer (1.6 against 0.2 ms, 2 threads; alike at batch 1)."""
    return torch.bmm(b[:, None, :], K.transpose(1, 2))[:, 0]


def exp_optimal_transport(scores: torch.Tensor, dustbin: torch.Tensor, iters: int,
                          mask0: torch.Tensor | None = None, mask1: torch.Tensor | None = None,
                          tol: float = 0.0) -> torch.Tensor:
    """Same result as `log_optimal_transport` (same iterates, same stopping rule), for inference.

    The first iteration is the reference's (log space). Its potentials u, v [B, M+1], [B, N+1] are
    then absorbed into K = exp(C + u + v), the plan after one iteration, and the remaining iterations
    update scalings a = mu / (K b), b = nu / (K^T a) with two batched matrix-vector products
    (stabilised Sinkhorn). K's exponents are floored at EXP_FLOOR; every iteration checks that the
    floored entries cannot matter (see SPREAD) and otherwise folds the scalings into u, v and
    recomputes K from the exact couplings. The result is C + u + v from the exact couplings.
    Differentiable (its in-place updates touch only tensors that backward does not need). Falls back to the reference for empty images, zero
    iterations, non-finite values or more than MAX_ABSORB foldings.
    """
    B, M, N = scores.shape
    if M == 0 or N == 0 or iters < 1 or not torch.isfinite(scores).all():
        return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
    couplings, log_mu, log_nu, norm, rows, cols = transport_problem(scores, dustbin, mask0, mask1)
    if not (rows[:, :-1].any(1) & cols[:, :-1].any(1)).all():  # a pair with an empty image
        return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
    mu, nu = log_mu.exp(), log_nu.exp()  # 0 where padded
    u = log_mu - _logsumexp_floored(couplings, 2)  # iteration 0 as the reference (v = 0)
    v = log_nu - _logsumexp_floored(couplings + u[:, :, None], 1)

    def kernel(u, v):
        return (couplings + u[:, :, None] + v[:, None, :]).clamp_(min=EXP_FLOOR).exp_()

    K = kernel(u, v)
    a, b = torch.ones_like(mu), torch.ones_like(nu)
    absorbed = 0
    for it in range(1, iters):
        Kb = _matvec(K, b).masked_fill_(~rows, 1.0)
        a = mu / Kb
        Ka = torch.bmm(a[:, None, :], K)[:, 0].masked_fill_(~cols, 1.0)
        b = nu / Ka
        spread = torch.maximum(b.amax(1) / Kb.amin(1), a.amax(1) / Ka.amin(1)).max().item()
        if not math.isfinite(spread):
            return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
        if tol > 0 and it % 10 == 9 and (a * _matvec(K, b) - mu).abs().sum(1).max() < tol:
            break  # the reference's stopping rule, at the same iterations
        if spread > math.exp(SPREAD) and it < iters - 1:
            absorbed += 1
            if absorbed > MAX_ABSORB:
                return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
            u = u + a.log().masked_fill_(~rows, 0.0)
            v = v + b.log().masked_fill_(~cols, 0.0)
            K = kernel(u, v)
            a, b = torch.ones_like(mu), torch.ones_like(nu)
    la, lb = a.log().masked_fill_(~rows, 0.0), b.log().masked_fill_(~cols, 0.0)
    if not (torch.isfinite(la).all() and torch.isfinite(lb).all()):
        return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
    u, v = u + la, v + lb
    return couplings + u[:, :, None] + v[:, None, :] - norm[:, None, None]
