"""SAM's inference as one graph: small pure functions where the eager model (sam.model.matcher.SAM.forward) branches
on data, so that torch.onnx can export the whole matcher (features in, matches out) for one pair.

What the eager fast path decides in Python at run time, and what the graph does instead:
- group token selection pads the image with k zero tokens of score -1e4 always (eager: only when M < k); top-k
  then picks the same tokens (`select_group_tokens`);
- attention: the reference layers (one similarity matrix, both softmaxes: `shared_cross_attention`), not the
  CPU-cache-dependent choice between shared-exp and flash attention of `fast_cross_attention` (same function);
- point pruning (width_confidence, LightGlue's adaptive heads): the confident unmatchable points are gathered out
  after each layer (NonZero + Gather, the eager one-pair path), and the eager loop's `break` once an image has no
  point left (or, with depth_confidence, once enough points are confident) becomes a `running` flag: a layer that
  the eager loop would not run leaves the tokens as they were (`adaptive_layers`);
- token grouping: eager returns the group tokens untouched for an image without keypoints, the graph selects them
  with `where` (`group_tokens`);
- Sinkhorn: the exp-domain iterations of `exp_optimal_transport` unrolled, same iterates. The eager loop folds the
  scalings into the potentials when they spread past e^SPREAD (never seen on real pairs: at most e^17.6 on graf
  at 2048 ALIKED keypoints with the shipped sam_aliked); the graph checks that every `fold_every` iterations and
  folds there (`sinkhorn`). Eager's fallback to the log-space reference for empty images changes only the
  assignment of rows / columns that have no match anyway;
- mutual filtering: the scores padded with one row and column that never win, so that images without keypoints
  need no branch (`mutual_matches`); θ is a graph input.
Each function is tested against the eager code in tests/test_onnx.py.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..model.adaptive import confidence_threshold, points_to_keep
from ..model.attention import merge_heads, split_heads
from ..model.encoding import keypoint_shape, normalize_keypoints
from ..model.matcher import SAM
from ..model.score import multi_level_scores
from ..model.sinkhorn import EXP_FLOOR, SPREAD, transport_problem

LOW = -1e30  # padding score of `mutual_matches`: below any log assignment, finite (no inf - inf)
FOLD_EVERY = 10  # Sinkhorn iterations between the graph's checks of the scalings' spread (see `sinkhorn`)


def unsupported(conf: dict) -> str | None:
    """Why a SAM config cannot be exported (one line), or None."""
    if conf["group_token"] == "random":
        return "group_token 'random' (an ablation: eval draws M random numbers) has no graph; export another model"
    if conf["bidirectional"] and conf["width_confidence"] > 0:
        return "width_confidence with bidirectional"
    if conf["sinkhorn_tol"] > 0:
        return "sinkhorn_tol > 0 (stopping on convergence) is not in the graph: export with sinkhorn_tol 0"
    return None


# ------------------------------------------------------------------------------------------- pure functions
def select_group_tokens(sel, f: torch.Tensor) -> torch.Tensor:
    """GroupTokenSelection.forward (eval, no mask) for any M >= 0: f [B, M, C] -> g [B, k, C]."""
    B, _, C = f.shape
    k = sel.k
    if sel.mode == "learnable":
        return sel.tokens[None].expand(B, -1, -1)
    s = sel.score(f).squeeze(-1)
    f = torch.cat([f, f.new_zeros(B, k, C)], 1)
    s = torch.cat([s, s.new_full((B, k), -1e4)], 1)
    top, idx = s.topk(k, dim=1, sorted=True)
    g = f.gather(1, idx[..., None].expand(-1, -1, C))
    return g * torch.sigmoid(top)[..., None]


def group_tokens(grouping, f: torch.Tensor, g: torch.Tensor, mask: torch.Tensor | None):
    """TokenGrouping.forward (eval) for any M >= 0 -> (group tokens [B, k, C], probabilities [B, M, k])."""
    if grouping.spatial is not None:
        g = g + grouping.spatial(grouping.norm_g(g).transpose(1, 2)).transpose(1, 2)
    fn = grouping.norm_x(f)
    if grouping.pre_attention:
        q = split_heads(grouping.pre_q(grouping.norm_pre(g)), grouping.heads)
        k, v = [split_heads(t, grouping.heads) for t in grouping.pre_kv(fn).chunk(2, -1)]
        sim = torch.einsum("bhkd,bhmd->bhkm", q, k) * q.shape[-1] ** -0.5
        if mask is not None:  # eager: no valid token attends to nothing and keeps g + pre_out(0)
            any_valid = mask.any(1)[:, None, None, None]
            sim = sim.masked_fill(~(mask[:, None, None, :] | ~any_valid), float("-inf"))
            out = sim.softmax(-1) @ v * any_valid
        else:
            out = sim.softmax(-1) @ v
        attended = g + grouping.pre_out(merge_heads(out))
        has_points = (torch.ones_like(f[:, :, 0]).sum(1) > 0)[:, None, None]  # eager: g itself when M == 0
        g = torch.where(has_points, attended, g)
    logits = torch.einsum("bkc,bmc->bkm", grouping.assign_q(g), grouping.assign_k(fn)) * g.shape[-1] ** -0.5
    soft = logits.log_softmax(1).exp()
    if grouping.hard:
        classes = torch.arange(g.shape[1], device=g.device)[None, :, None]
        assign = (classes == soft.argmax(1, keepdim=True)).to(soft)
    else:
        assign = soft
    if mask is not None:
        assign = assign * mask[:, None, :].to(assign)
    pooled = (assign @ grouping.assign_v(fn)) / (assign.sum(-1, keepdim=True) + 1.0)
    g = g + grouping.assign_out(pooled)
    if grouping.channel is not None:
        g = g + grouping.channel(grouping.norm_channel(g))
    return g, soft.transpose(1, 2)


def rotary_angles(rotary, kn: torch.Tensor, shape: torch.Tensor | None):
    """RotaryPositions.forward for the image tokens alone -> (cos, sin) [B, 1, M, D]; each angle repeated for its
    channel pair by a stack (onnxruntime refuses the reshape with -1 that repeat_interleave exports as at M = 0)."""
    phi = rotary.Wr(kn)
    if rotary.scale_ori is not None:
        phi = phi + rotary.scale_ori(shape)
    B, M, half = phi.shape
    phi = torch.stack([phi, phi], -1).reshape(B, M, 2 * half)[:, None]
    return phi.cos(), phi.sin()


def count(t: torch.Tensor) -> torch.Tensor:
    """The length of a 1-d tensor as a 0-d int64 tensor (0 for an empty one): a shape the graph computes."""
    return torch.ones_like(t).sum()


def _with_groups(f, g, rope, k):
    """[image tokens | group tokens] and their rotary (cos, sin): angle 0 for the group tokens."""
    x = torch.cat([f, g], 1)
    if rope is None:
        return x, None
    cos, sin = rope
    ones = cos.new_ones(cos.shape[0], 1, k, cos.shape[3])
    return x, (torch.cat([cos, ones], 2), torch.cat([sin, torch.zeros_like(ones)], 2))


def run_layer(layer, f0, g0, f1, g1, rope0, rope1):
    """One attention layer (reference path: shared cross-attention) on separate image / group tokens."""
    k = g0.shape[1]
    x0, r0 = _with_groups(f0, g0, rope0, k)
    x1, r1 = _with_groups(f1, g1, rope1, k)
    x0, x1 = layer(x0, x1, None, None, fast=False, flash_cross=False, rope0=r0, rope1=r1)
    m, n = f0.shape[1], f1.shape[1]
    return x0[:, :m], x0[:, m:], x1[:, :n], x1[:, n:]


def adaptive_layers(sam: SAM, f0, g0, f1, g1, rope0, rope1):
    """SAM._adaptive_layers for one pair as a graph -> (f0 [1, M, C], g0, f1, g1, kept0 [1, M] bool or None,
    kept1). Pruned points keep the tokens they left with; a layer the eager loop would not run (an image without
    points left, or early stopping) leaves the tokens unchanged."""
    depth, width = sam.conf["depth_confidence"], sam.conf["width_confidence"]
    layers = sam.layers
    L = len(layers)
    M, N = f0.shape[1], f1.shape[1]
    feat0, feat1 = f0, f1
    idx0 = torch.arange(M, device=f0.device)
    idx1 = torch.arange(N, device=f1.device)
    running = None
    for i, layer in enumerate(layers):
        n0, ng0, n1, ng1 = run_layer(layer, f0, g0, f1, g1, rope0, rope1)
        if running is None:
            f0, g0, f1, g1 = n0, ng0, n1, ng1
        else:
            f0, g0, f1, g1 = (torch.where(running, new, old) for new, old in ((n0, f0), (ng0, g0), (n1, f1), (ng1, g1)))
        if i == L - 1:
            break
        go = (count(idx0) > 0) & (count(idx1) > 0)
        if running is not None:
            go = go & running
        threshold = confidence_threshold(i, L)
        c0, c1 = sam.adaptive.confidence(i, f0), sam.adaptive.confidence(i, f1)
        if depth > 0:  # eager: should_stop over the pair's points
            go = go & ~(torch.cat([c0 > threshold, c1 > threshold], 1).float().mean() > depth)
        if width > 0:
            keep0 = points_to_keep(c0, sam.adaptive.matchable(i, f0), threshold, width) | ~go
            keep1 = points_to_keep(c1, sam.adaptive.matchable(i, f1), threshold, width) | ~go
            feat0, feat1 = feat0.index_copy(1, idx0, f0), feat1.index_copy(1, idx1, f1)
            sel0, sel1 = keep0[0].nonzero()[:, 0], keep1[0].nonzero()[:, 0]
            f0, f1 = f0.index_select(1, sel0), f1.index_select(1, sel1)
            idx0, idx1 = idx0.index_select(0, sel0), idx1.index_select(0, sel1)
            if rope0 is not None:
                rope0 = tuple(r.index_select(2, sel0) for r in rope0)
                rope1 = tuple(r.index_select(2, sel1) for r in rope1)
        running = go
    if width <= 0:
        return f0, g0, f1, g1, None, None
    kept0 = torch.zeros_like(feat0[:, :, 0]).index_fill(1, idx0, 1.0) > 0
    kept1 = torch.zeros_like(feat1[:, :, 0]).index_fill(1, idx1, 1.0) > 0
    return feat0.index_copy(1, idx0, f0), g0, feat1.index_copy(1, idx1, f1), g1, kept0, kept1


def _lse_floored(x: torch.Tensor, dim: int) -> torch.Tensor:
    m = x.amax(dim, keepdim=True)
    return (x - m).clamp(min=EXP_FLOOR).exp().sum(dim).log() + m.squeeze(dim)


def sinkhorn(scores: torch.Tensor, dustbin: torch.Tensor, iters: int, mask0=None, mask1=None,
             fold_every: int = FOLD_EVERY) -> torch.Tensor:
    """exp_optimal_transport's iterates, unrolled: log P [B, M+1, N+1]. Every `fold_every` iterations (0: never)
    the scalings are folded into the potentials where they spread past e^SPREAD, as the eager loop does at the
    iteration they do (there it is checked at every one)."""
    couplings, log_mu, log_nu, norm, rows, cols = transport_problem(scores, dustbin, mask0, mask1)
    mu, nu = log_mu.exp(), log_nu.exp()
    if iters < 1:
        return couplings - norm[:, None, None]
    u = log_mu - _lse_floored(couplings, 2)
    v = log_nu - _lse_floored(couplings + u[:, :, None], 1)

    def kernel(u, v):
        return (couplings + u[:, :, None] + v[:, None, :]).clamp(min=EXP_FLOOR).exp()

    K = kernel(u, v)
    a, b = torch.ones_like(mu), torch.ones_like(nu)
    one = torch.ones((), dtype=scores.dtype, device=scores.device)
    for it in range(1, iters):
        Kb = torch.where(rows, (K @ b[:, :, None])[:, :, 0], one)
        a = mu / Kb
        Ka = torch.where(cols, (a[:, None, :] @ K)[:, 0], one)
        b = nu / Ka
        if fold_every and it % fold_every == 0 and it < iters - 1:
            spread = torch.maximum(b.amax(1) / Kb.amin(1), a.amax(1) / Ka.amin(1)).max()
            fold = spread > math.exp(SPREAD)
            fu = u + torch.where(rows, a.log(), 0.0)
            fv = v + torch.where(cols, b.log(), 0.0)
            K = torch.where(fold, kernel(fu, fv), K)
            u, v = torch.where(fold, fu, u), torch.where(fold, fv, v)
            a, b = torch.where(fold, torch.ones_like(a), a), torch.where(fold, torch.ones_like(b), b)
    u = u + torch.where(rows, a.log(), 0.0)
    v = v + torch.where(cols, b.log(), 0.0)
    return couplings + u[:, :, None] + v[:, None, :] - norm[:, None, None]


def mutual_matches(log_p: torch.Tensor, threshold: torch.Tensor, mask0=None, mask1=None):
    """filter_matches for any M, N >= 0 without a branch: the real scores are padded with a row and a column of LOW
    (they never win, and an empty image's side is all padding) -> matches0 [B, M], matches1 [B, N],
    matching_scores0 [B, M], matching_scores1 [B, N]."""
    M, N = log_p.shape[1] - 1, log_p.shape[2] - 1
    s = F.pad(log_p[:, :M, :N], (0, 1, 0, 1), value=LOW)
    max0, max1 = s.max(2), s.max(1)
    idx0, idx1 = max0.indices, max1.indices  # [B, M + 1], [B, N + 1]
    rows = torch.arange(M + 1, device=s.device)[None]
    cols = torch.arange(N + 1, device=s.device)[None]
    mutual0 = (rows == idx1.gather(1, idx0)) & (idx0 < N) & (rows < M)
    mutual1 = (cols == idx0.gather(1, idx1)) & (idx1 < M) & (cols < N)
    zero = torch.zeros((), dtype=s.dtype, device=s.device)
    mscores0 = torch.where(mutual0, max0.values.exp(), zero)
    mscores1 = torch.where(mutual1, mscores0.gather(1, idx1), zero)
    valid0 = mutual0 & (mscores0 > threshold)
    valid0, mscores0, idx0 = valid0[:, :M], mscores0[:, :M], idx0[:, :M]
    if mask0 is not None:
        valid0 = valid0 & mask0
    valid0_padded = F.pad(valid0, (0, 1), value=False)
    valid1 = (mutual1 & valid0_padded.gather(1, idx1))[:, :N]
    mscores1, idx1 = mscores1[:, :N], idx1[:, :N]
    if mask1 is not None:
        valid1 = valid1 & mask1
    matches0 = torch.where(valid0, idx0, torch.full_like(idx0, -1))
    matches1 = torch.where(valid1, idx1, torch.full_like(idx1, -1))
    return matches0, matches1, torch.where(valid0, mscores0, zero), torch.where(valid1, mscores1, zero)


# ------------------------------------------------------------------------------------------------- the model
INPUTS = ("keypoints0", "descriptors0", "scores0", "image_size0", "keypoints1", "descriptors1", "scores1",
          "image_size1", "match_threshold")
SHAPE_INPUTS = ("scales0", "oris0", "scales1", "oris1")
OUTPUTS = ("matches0", "matches1", "matching_scores0", "matching_scores1", "groups0", "groups1")


def input_names(conf: dict) -> list[str]:
    return list(INPUTS) + (list(SHAPE_INPUTS) if conf["scale_ori"] else [])


class GraphSAM(nn.Module):
    """A trained SAM's inference on one pair (batch 1, no padding) as an exportable graph: forward(keypoints0
    [1, M, 2], descriptors0 [1, M, D], scores0 [1, M], image_size0 [1, 2], the same of image 1, match_threshold
    [] (θ), with scale_ori also scales0, oris0, scales1, oris1 [1, M]) -> OUTPUTS. M, N >= 0."""

    def __init__(self, sam: SAM, fold_every: int = FOLD_EVERY):
        super().__init__()
        why = unsupported(sam.conf)
        if why:
            raise ValueError(f"cannot export this SAM: {why}")
        self.sam, self.fold_every = sam.eval(), fold_every

    def _encode(self, kpts, desc, scores, size, scales, oris):
        sam, c = self.sam, self.sam.conf
        kn = normalize_keypoints(kpts, size, c["keypoint_norm"])
        shape = keypoint_shape(scales, oris, size, c["keypoint_norm"]) if c["scale_ori"] else None
        f = sam.posenc(sam.input_proj(desc), kn, scores, None, shape)
        return f, None if sam.rotary is None else rotary_angles(sam.rotary, kn, shape)

    def _network(self, inputs: tuple):
        """scores [1, M, N], group probabilities of both images, kept masks (None without pruning)."""
        sam = self.sam
        (k0, d0, s0, z0, k1, d1, s1, z1), shape = inputs[:8], inputs[8:]
        sc0, or0, sc1, or1 = shape if shape else (None,) * 4
        f0, rope0 = self._encode(k0, d0, s0, z0, sc0, or0)
        f1, rope1 = self._encode(k1, d1, s1, z1, sc1, or1)
        g0, g1 = select_group_tokens(sam.group_selection, f0), select_group_tokens(sam.group_selection, f1)
        adaptive = sam.adaptive is not None and max(sam.conf["depth_confidence"], sam.conf["width_confidence"]) > 0
        kept0 = kept1 = None
        if adaptive:
            f0, g0, f1, g1, kept0, kept1 = adaptive_layers(sam, f0, g0, f1, g1, rope0, rope1)
        else:
            for layer in sam.layers:
                f0, g0, f1, g1 = run_layer(layer, f0, g0, f1, g1, rope0, rope1)
        g0, probs0 = group_tokens(sam.grouping, f0, g0, kept0)
        g1, probs1 = group_tokens(sam.grouping, f1, g1, kept1)
        alpha = sam.log_alpha.exp()
        if sam.conf["group_score"]:
            scores = multi_level_scores(sam.final_proj(f0), sam.final_proj(f1), sam.group_proj(g0), sam.group_proj(g1),
                                        probs0, probs1, alpha, sam.beta)
        else:
            scores = multi_level_scores(sam.final_proj(f0), sam.final_proj(f1), alpha=alpha)
        return scores, probs0, probs1, kept0, kept1

    def forward(self, keypoints0, descriptors0, scores0, image_size0, keypoints1, descriptors1, scores1, image_size1,
                match_threshold, scales0=None, oris0=None, scales1=None, oris1=None):
        sam = self.sam
        a = (keypoints0, descriptors0, scores0, image_size0, keypoints1, descriptors1, scores1, image_size1)
        b = (keypoints1, descriptors1, scores1, image_size1, keypoints0, descriptors0, scores0, image_size0)
        shape = (scales0, oris0, scales1, oris1) if sam.conf["scale_ori"] else ()
        scores, probs0, probs1, kept0, kept1 = self._network(a + shape)
        if sam.conf["bidirectional"]:
            back = self._network(b + ((scales1, oris1, scales0, oris0) if shape else ()))[0]
            scores = 0.5 * (scores + back.transpose(1, 2))
        log_p = sinkhorn(scores, sam.dustbin, sam.conf["sinkhorn_iterations"], kept0, kept1, self.fold_every)
        m0, m1, ms0, ms1 = mutual_matches(log_p, match_threshold, kept0, kept1)
        return m0, m1, ms0, ms1, probs0.argmax(-1), probs1.argmax(-1)
