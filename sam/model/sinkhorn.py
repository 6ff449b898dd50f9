"""Optimal transport with one learnable dustbin score and SuperGlue's marginals (DESIGN.md 7).

`log_optimal_transport` is the reference (log-space iterations). `exp_optimal_transport` runs the very same
iterates in the exp domain (two matrix-vector products per iteration instead of two log-sum-exps, one exp()
in all instead of two per iteration) for inference and training (it is differentiable: the gradients are the
reference's, tested; training's backward of the iterations is written out, `_ScalingUpdates`), and falls back
to the reference when fp32 cannot hold its scalings.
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


def _vecmat(a: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """K^T a for K [B, M, N], a [B, M] -> [B, N]."""
    return torch.bmm(a[:, None, :], K)[:, 0]


def _scaling_update(K, b, mu, nu, rows, cols):
    """One update a = mu / (K b), b = nu / (K^T a), masked rows / columns held at 1 in K b / K^T a.
    -> (a, b, K b, K^T a)."""
    Kb = _matvec(K, b).masked_fill_(~rows, 1.0)
    a = mu / Kb
    Ka = _vecmat(a, K).masked_fill_(~cols, 1.0)
    return a, nu / Ka, Kb, Ka


def _spread_status(a, b, Kb, Ka, last: bool) -> str | None:
    """After an update: "nonfinite" where the scalings are not finite, "fold" where they have drifted so far (see
    SPREAD) that they must be folded into K before another update (never after the `last` one), else None."""
    spread = torch.maximum(b.amax(1) / Kb.amin(1), a.amax(1) / Ka.amin(1)).max().item()
    if not math.isfinite(spread):
        return "nonfinite"
    return "fold" if spread > math.exp(SPREAD) and not last else None


class _ScalingUpdates(torch.autograd.Function):
    """Up to `steps` scaling updates a = mu / (K b), b = nu / (K^T a) from b = 1 (masked rows / columns held at 1
    in K b / K^T a): the very iterates of `exp_optimal_transport`'s loop, with the unrolled iterations' exact
    gradient with respect to K written out. Autograd would write two full [B, M+1, N+1] outer products per
    iteration and add them into K's gradient; here the rank-1 terms are stacked and summed by one batched GEMM,
    and only vectors are kept for backward.
    forward(K, mu, nu, rows, cols, steps, info) -> (a, b) after info["steps"] updates: all of them, or fewer where
    the scalings must be folded into K first (info["status"] "fold", as the loop's SPREAD rule) or are not finite
    ("nonfinite"); otherwise "done"."""

    @staticmethod
    def forward(ctx, K, mu, nu, rows, cols, steps, info):
        b = torch.ones_like(nu)
        As, Bs, Kbs, Kas = [], [b], [], []
        info["status"] = "done"
        for i in range(steps):
            a, b, Kb, Ka = _scaling_update(K, b, mu, nu, rows, cols)
            As.append(a), Bs.append(b), Kbs.append(Kb), Kas.append(Ka)
            status = _spread_status(a, b, Kb, Ka, last=i == steps - 1)
            if status:
                info["status"] = status
                break
        info["steps"] = len(As)
        ctx.save_for_backward(K, torch.stack(As), torch.stack(Bs), torch.stack(Kbs), torch.stack(Kas), rows, cols)
        return a, b

    @staticmethod
    def backward(ctx, grad_a, grad_b):
        K, As, Bs, Kbs, Kas, rows, cols = ctx.saved_tensors
        ga = torch.zeros_like(As[0]) if grad_a is None else grad_a
        gb = torch.zeros_like(Bs[0]) if grad_b is None else grad_b
        left, right = [], []  # dL/dK = sum_i left_i right_i^T
        for t in reversed(range(len(As))):  # update t: Kb = K b_t, a = mu / Kb, Ka = K^T a, b_{t+1} = nu / Ka
            a, Kb, Ka = As[t], Kbs[t], Kas[t]
            g_ka = (-gb * Bs[t + 1] / Ka).masked_fill_(~cols, 0.0)
            ga = ga + _matvec(K, g_ka)
            g_kb = (-ga * a / Kb).masked_fill_(~rows, 0.0)
            gb = _vecmat(g_kb, K)
            left += [a, g_kb]
            right += [g_ka, Bs[t]]
            ga = torch.zeros_like(ga)  # an earlier update's a reaches the output only through its own Ka
        grad_K = torch.bmm(torch.stack(left, 2), torch.stack(right, 1))
        return grad_K, None, None, None, None, None, None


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
    Differentiable: with autograd on (training, tol 0) the scaling updates between foldings run as
    `_ScalingUpdates`, whose hand-written backward is the unrolled iterations' exact gradient at a fraction of
    autograd's memory traffic; the foldings and everything around them are ordinary autograd. Falls back to the
    reference for empty images, zero iterations, non-finite values or more than MAX_ABSORB foldings.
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

    def fold(u, v, a, b):
        """The scalings folded into the potentials, K recomputed from the exact couplings, a = b = 1."""
        u, v = u + a.log().masked_fill(~rows, 0.0), v + b.log().masked_fill(~cols, 0.0)
        return u, v, kernel(u, v), torch.ones_like(mu), torch.ones_like(nu)

    K = kernel(u, v)
    a, b = torch.ones_like(mu), torch.ones_like(nu)
    absorbed = 0
    if K.requires_grad and tol == 0:  # training: the loop's iterates and foldings, a cheaper exact backward
        done = 1
        while done < iters:
            info = {}
            a, b = _ScalingUpdates.apply(K, mu, nu, rows, cols, iters - done, info)
            done += info["steps"]
            if info["status"] == "nonfinite":
                return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
            if info["status"] == "fold":
                absorbed += 1
                if absorbed > MAX_ABSORB:
                    return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
                u, v, K, a, b = fold(u, v, a, b)
    else:
        for it in range(1, iters):
            a, b, Kb, Ka = _scaling_update(K, b, mu, nu, rows, cols)
            status = _spread_status(a, b, Kb, Ka, last=it == iters - 1)
            if status == "nonfinite":
                return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
            if tol > 0 and it % 10 == 9 and (a * _matvec(K, b) - mu).abs().sum(1).max() < tol:
                break  # the reference's stopping rule, at the same iterations
            if status == "fold":
                absorbed += 1
                if absorbed > MAX_ABSORB:
                    return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
                u, v, K, a, b = fold(u, v, a, b)
    la, lb = a.log().masked_fill_(~rows, 0.0), b.log().masked_fill_(~cols, 0.0)
    if not (torch.isfinite(la).all() and torch.isfinite(lb).all()):
        return log_optimal_transport(scores, dustbin, iters, mask0, mask1, tol)
    u, v = u + la, v + lb
    return couplings + u[:, :, None] + v[:, None, :] - norm[:, None, None]
