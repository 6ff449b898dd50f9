"""Multi-level feature attention (paper Eq. 4-5): self- and cross-attention on [image tokens; group tokens].

The cross-attention similarity S = Q0 K1^T / sqrt(d) is computed once and used both ways:
softmax(S) V1 for image 0 and softmax(S^T) V0 for image 1.

Inference fast path (`MultiLevelAttentionLayer.forward(..., fast=True)`, no autograd): one exp of S
serves both softmaxes for small problems, two flash-attention calls for large ones (cheaper than
materialising S once it leaves the cache), and out_self / out_cross are folded into the first MLP layer.
Same function, float rounding aside.

Training (autograd on) takes the reference layer with the cross-attention the model's `train_cross_attention`
names: "flash" (the default: the two fused calls, differentiable, the reference's gradients; S and its two
softmaxes are never stored for backward) or "shared" (the reference, S materialised once).

`SequentialAttentionLayer` (`model.layer_type: sequential`, not in the paper) is LightGlue's layer instead: a
self-attention block, then a cross-attention block, each with its own projections and MLP, so that a pretrained
LightGlue's transformer can be SAM's start (sam.model.lightglue_start, `samcli lightglue-start`).
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .encoding import apply_rotary, mlp
from .sinkhorn import EXP_FLOOR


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


def sdpa(q, k, v, attn_mask=None, scale=None):
    """`F.scaled_dot_product_attention`, except in CPU training under bf16 autocast, where it runs in fp32 on
    upcast inputs and returns bf16: torch's CPU flash-attention backward is slower in bf16 than in fp32 (8 pairs,
    4 heads, 514 tokens, head size 32, fwd + bwd on 2 threads of an AMX Xeon: 30-49 against 23-32 ms over several
    runs), and fp32 is the reference's arithmetic. The fused bf16 forward is fast and kept at inference."""
    if q.dtype == torch.bfloat16 and q.device.type == "cpu" and torch.is_grad_enabled():
        with torch.autocast("cpu", enabled=False):
            out = F.scaled_dot_product_attention(q.float(), k.float(), v.float(), attn_mask=attn_mask, scale=scale)
        return out.to(q.dtype)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, scale=scale)


def flash_cross_attention(q0, k0, v0, q1, k1, v1, mask0=None, mask1=None):
    """`shared_cross_attention` as two fused attention calls: softmax(S) V1 = SDPA(q0, k1, v1) and
    softmax(S^T) V0 = SDPA(k1, q0, v0) with S's scale. Same shapes, same values up to rounding, differentiable;
    in training ~3x less time than materialising S (fwd + bwd, 8 pairs of 514 tokens, 4 heads, on a CPU)."""
    scale = q0.shape[-1] ** -0.5
    m1 = mask1[:, None, None, :] if mask1 is not None else None
    m0 = mask0[:, None, None, :] if mask0 is not None else None
    return sdpa(q0, k1, v1, attn_mask=m1, scale=scale), sdpa(k1, q0, v0, attn_mask=m0, scale=scale)


def l2_cache_mib(path: str = "/sys/devices/system/cpu/cpu0/cache/index2/size") -> float | None:
    """Per-core L2 cache in MiB as Linux reports it ('2048K'), or None where it does not."""
    try:
        text = Path(path).read_text().strip().upper()
        return float(text[:-1]) / 1024 if text.endswith("K") else float(text[:-1]) if text.endswith("M") else None
    except (OSError, ValueError):
        return None


def shared_exp_max_elements(l2_mib: float | None) -> int:
    """Largest B*H*M'*N' for which materialising exp(S) once beats two flash-attention calls on a CPU: ~3.5M
    elements per MiB of per-core L2, from the crossovers on two 2-core machines (4 heads): an Intel Xeon with 2 MiB
    (shared exp faster up to ~1.4k x 1.4k tokens, 7M) and an AMD EPYC with 512 KiB (faster at 512 keypoints, 1.06M;
    slower at 1024, 4.2M: 179 against 165 ms a pair for the shipped model). 7M where the cache size is unknown."""
    return int(3.5e6 * l2_mib) if l2_mib else 7_000_000


SHARED_EXP_MAX_ELEMENTS = shared_exp_max_elements(l2_cache_mib())
UNDERFLOW_SUM = 1e-20  # a softmax denominator below this after the shared shift: recompute exactly
# exp(S - max S) is floored at e^EXP_FLOOR (Sinkhorn's floor): adds < N' e^-80 / UNDERFLOW_SUM ~ 1e-11
# relative to a softmax, and keeps exp() off its underflow slow path (~50x slower on CPU).


def _shared_exp_cross_attention(q0, v0, k1, v1, mask0=None, mask1=None):
    """Both softmaxes from one E = exp(S - max S) per (batch, head). Padded query rows come out 0 (the
    reference gives them attention over valid keys; padded tokens never reach a valid output).
    Returns None when a valid row or column of E sums below UNDERFLOW_SUM (fp32 would lose it)."""
    sim = torch.matmul(q0 * q0.shape[-1] ** -0.5, k1.transpose(-1, -2))
    invalid = None
    if mask0 is not None or mask1 is not None:
        invalid = ~_outer_mask(mask0, mask1, sim)[:, None]
        sim.masked_fill_(invalid, float("-inf"))  # out of the max
    E = sim.sub_(sim.amax((-2, -1), keepdim=True)).clamp_(min=EXP_FLOOR).exp_()
    if invalid is not None:
        E.masked_fill_(invalid, 0.0)
    s0, s1 = E.sum(-1), E.sum(-2)  # [B, H, M'], [B, H, N']
    ok0 = s0 if mask0 is None else s0.masked_fill(~mask0[:, None], 1.0)
    ok1 = s1 if mask1 is None else s1.masked_fill(~mask1[:, None], 1.0)
    if ok0.amin() < UNDERFLOW_SUM or ok1.amin() < UNDERFLOW_SUM:
        return None
    out0 = torch.matmul(E, v1).div_(s0.clamp_min(UNDERFLOW_SUM)[..., None])
    out1 = torch.matmul(E.transpose(-1, -2), v0).div_(s1.clamp_min(UNDERFLOW_SUM)[..., None])
    return out0, out1


def _outer_mask(mask0, mask1, sim):
    B, _, M, N = sim.shape
    m0 = mask0 if mask0 is not None else torch.ones(B, M, dtype=torch.bool, device=sim.device)
    m1 = mask1 if mask1 is not None else torch.ones(B, N, dtype=torch.bool, device=sim.device)
    return m0[:, :, None] & m1[:, None, :]


def fast_cross_attention(q0, k0, v0, q1, k1, v1, mask0=None, mask1=None):
    """Inference-only `shared_cross_attention` (same shapes, same values up to rounding).

    CPU and small: one exp(S) per chunk of pairs (chunked so each chunk stays under
    SHARED_EXP_MAX_ELEMENTS). Otherwise (large, CUDA, or fp32 underflow): flash attention both ways:
    softmax(S) V1 = SDPA(q0, k1, v1) and softmax(S^T) V0 = SDPA(k1, q0, v0), same scale.
    """
    B, H, M, D = q0.shape
    N = k1.shape[2]
    per_pair = H * M * N
    # bf16 (autocast): the fused kernel's bf16 path beats elementwise passes over a bf16 S at every size
    if q0.device.type == "cpu" and q0.dtype == torch.float32 and 0 < per_pair <= SHARED_EXP_MAX_ELEMENTS:
        chunk = max(1, SHARED_EXP_MAX_ELEMENTS // per_pair)
        outs = []
        for s in range(0, B, chunk):
            sl = slice(s, s + chunk)
            o = _shared_exp_cross_attention(q0[sl], v0[sl], k1[sl], v1[sl],
                                            None if mask0 is None else mask0[sl], None if mask1 is None else mask1[sl])
            if o is None:
                break
            outs.append(o)
        else:
            if len(outs) == 1:
                return outs[0]
            return torch.cat([o[0] for o in outs]), torch.cat([o[1] for o in outs])
    return flash_cross_attention(q0, k0, v0, q1, k1, v1, mask0, mask1)


def self_attention(q, k, v, mask=None, rope=None):
    """Scaled dot-product self-attention with padded keys masked. [B, H, N, D] -> [B, H, N, D]. With `rope`
    ((cos, sin) [B, 1, N, D], sam.model.encoding.RotaryPositions) queries and keys are rotated first."""
    if rope is not None:
        q, k = apply_rotary(q, rope), apply_rotary(k, rope)
    attn_mask = mask[:, None, None, :] if mask is not None else None
    return sdpa(q, k, v, attn_mask=attn_mask)


def set_queries_and_keys(qkv: nn.Linear, w: torch.Tensor) -> None:
    """In a packed [Q; K; V] projection (C -> 3C), queries and keys become `w` [C, C] with zero bias; V unchanged."""
    C = w.shape[0]
    with torch.no_grad():
        qkv.weight[:C] = w
        qkv.weight[C:2 * C] = w
        qkv.bias[:2 * C] = 0.0


class MultiLevelAttentionLayer(nn.Module):
    """One layer: x <- x + MLP([x | SA | CA]) for both images (MLP_s and MLP_t, separate by default).
    With separate_mlps=False both images go through `mlp0` (no `mlp1` module: one set of weights to save), and
    the layer, like the whole model, treats the two images alike: exchanging them exchanges the outputs."""

    def __init__(self, dim: int, num_heads: int, separate_mlps: bool = True):
        super().__init__()
        self.heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out_self = nn.Linear(dim, dim)
        self.out_cross = nn.Linear(dim, dim)
        self.mlp0 = mlp([3 * dim, 2 * dim, dim], norm="ln")
        if separate_mlps:
            self.mlp1 = mlp([3 * dim, 2 * dim, dim], norm="ln")

    @property
    def mlps(self) -> tuple[nn.Module, nn.Module]:
        """(MLP of image 0, MLP of image 1): the same module when shared."""
        return self.mlp0, self._modules.get("mlp1", self.mlp0)

    def init_attention_as_retrieval(self, w: torch.Tensor) -> None:
        """Q = K = `w` (see SAM.conf qk_init_gain); V unchanged."""
        set_queries_and_keys(self.qkv, w)

    def _qkv(self, x):
        return [split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1)]

    def _folded_mlp_input(self, mlp):
        """(W, b) of mlp[0] with out_self and out_cross folded in: Linear([x | sa | ca]) of the raw attention
        outputs equals mlp[0]([x | out_self(sa) | out_cross(ca)]). Cached until a parameter changes."""
        lin, C = mlp[0], self.out_self.weight.shape[0]
        params = (lin.weight, lin.bias, self.out_self.weight, self.out_self.bias, self.out_cross.weight, self.out_cross.bias)
        key = tuple((p.data_ptr(), p._version, p.dtype) for p in params)
        cache = self.__dict__.setdefault("_fold_cache", {})
        hit = cache.get(id(mlp))
        if hit is not None and hit[0] == key:
            return hit[1]
        with torch.inference_mode(False), torch.no_grad():  # ordinary tensors, usable under no_grad too
            W = lin.weight
            Wx, Ws, Wc = W[:, :C], W[:, C:2 * C], W[:, 2 * C:]
            Wf = torch.cat([Wx, Ws @ self.out_self.weight, Wc @ self.out_cross.weight], 1).contiguous()
            bf = lin.bias + Ws @ self.out_self.bias + Wc @ self.out_cross.bias
        cache[id(mlp)] = (key, (Wf, bf))
        return Wf, bf

    def _mlp_fast(self, mlp, x, sa, ca):
        Wf, bf = self._folded_mlp_input(mlp)
        h = F.linear(torch.cat([x, sa, ca], -1), Wf, bf)
        for i in range(1, len(mlp)):
            h = mlp[i](h)
        return x + h

    def _forward_fast(self, x0, x1, mask0=None, mask1=None, rope0=None, rope1=None):
        M = x0.shape[1]
        if x0.shape[0] == x1.shape[0]:  # one projection GEMM for both images
            q, k, v = self._qkv(torch.cat([x0, x1], 1))
            q0, k0, v0 = q[:, :, :M], k[:, :, :M], v[:, :, :M]
            q1, k1, v1 = q[:, :, M:], k[:, :, M:], v[:, :, M:]
        else:
            q0, k0, v0 = self._qkv(x0)
            q1, k1, v1 = self._qkv(x1)
        sa0 = merge_heads(self_attention(q0, k0, v0, mask0, rope0))
        sa1 = merge_heads(self_attention(q1, k1, v1, mask1, rope1))
        ca0, ca1 = fast_cross_attention(q0, k0, v0, q1, k1, v1, mask0, mask1)
        ca0, ca1 = merge_heads(ca0), merge_heads(ca1)
        mlp0, mlp1 = self.mlps
        return self._mlp_fast(mlp0, x0, sa0, ca0), self._mlp_fast(mlp1, x1, sa1, ca1)

    def forward(self, x0, x1, mask0=None, mask1=None, fast: bool = False, flash_cross: bool = False,
                rope0=None, rope1=None):
        """x0 [B, M', C], x1 [B, N', C] (image + group tokens); masks [B, M'], [B, N'] -> updated x0, x1.
        rope0 / rope1: rotary (cos, sin) of each image's tokens for self-attention (None: no rotary encoding).
        fast=True: the inference path (call it only without autograd). flash_cross: the reference layer with
        `flash_cross_attention` instead of `shared_cross_attention` (training's default)."""
        if fast:
            return self._forward_fast(x0, x1, mask0, mask1, rope0, rope1)
        q0, k0, v0 = self._qkv(x0)
        q1, k1, v1 = self._qkv(x1)
        sa0 = merge_heads(self_attention(q0, k0, v0, mask0, rope0))
        sa1 = merge_heads(self_attention(q1, k1, v1, mask1, rope1))
        cross_attention = flash_cross_attention if flash_cross else shared_cross_attention
        ca0, ca1 = cross_attention(q0, k0, v0, q1, k1, v1, mask0, mask1)
        ca0, ca1 = merge_heads(ca0), merge_heads(ca1)
        mlp0, mlp1 = self.mlps
        x0 = x0 + mlp0(torch.cat([x0, self.out_self(sa0), self.out_cross(ca0)], -1))
        x1 = x1 + mlp1(torch.cat([x1, self.out_self(sa1), self.out_cross(ca1)], -1))
        return x0, x1


class SequentialAttentionLayer(nn.Module):
    """LightGlue's layer (Lindenberger et al., ICCV 2023) on SAM's tokens: x <- x + MLP_s([x | SA(x)]), then
    x <- x + MLP_c([x | CA(x)]). Unlike the paper's joint layer, self- and cross-attention have their own
    projections; cross-attention uses one projection for queries and keys (S = qk0 qk1^T / sqrt(d), LightGlue's
    bidirectional attention), so the layer treats the two images alike. separate_mlps=False: one MLP per block for
    both images (LightGlue's); True: one per image and block."""

    def __init__(self, dim: int, num_heads: int, separate_mlps: bool = True):
        super().__init__()
        self.heads = num_heads
        self.self_qkv = nn.Linear(dim, 3 * dim)
        self.self_out = nn.Linear(dim, dim)
        self.cross_qk = nn.Linear(dim, dim)
        self.cross_v = nn.Linear(dim, dim)
        self.cross_out = nn.Linear(dim, dim)
        self.self_mlp0 = mlp([2 * dim, 2 * dim, dim], norm="ln")
        self.cross_mlp0 = mlp([2 * dim, 2 * dim, dim], norm="ln")
        if separate_mlps:
            self.self_mlp1 = mlp([2 * dim, 2 * dim, dim], norm="ln")
            self.cross_mlp1 = mlp([2 * dim, 2 * dim, dim], norm="ln")

    @property
    def mlps(self) -> tuple[nn.Module, ...]:
        """(self MLP of image 0, of image 1, cross MLP of image 0, of image 1): the same module when shared."""
        return (self.self_mlp0, self._modules.get("self_mlp1", self.self_mlp0),
                self.cross_mlp0, self._modules.get("cross_mlp1", self.cross_mlp0))

    def init_attention_as_retrieval(self, w: torch.Tensor) -> None:
        """Queries and keys of both blocks start as `w` (see SAM.conf qk_init_gain)."""
        set_queries_and_keys(self.self_qkv, w)
        with torch.no_grad():
            self.cross_qk.weight.copy_(w)
            self.cross_qk.bias.zero_()

    def _self_block(self, x, mlp, mask, rope):
        q, k, v = [split_heads(t, self.heads) for t in self.self_qkv(x).chunk(3, dim=-1)]
        message = self.self_out(merge_heads(self_attention(q, k, v, mask, rope)))
        return x + mlp(torch.cat([x, message], -1))

    def forward(self, x0, x1, mask0=None, mask1=None, fast: bool = False, flash_cross: bool = False,
                rope0=None, rope1=None):
        """As MultiLevelAttentionLayer.forward: x0 [B, M', C], x1 [B, N', C] -> updated x0, x1. fast=True (no
        autograd) takes `fast_cross_attention`, flash_cross the two fused calls, else S is materialised once."""
        smlp0, smlp1, cmlp0, cmlp1 = self.mlps
        x0 = self._self_block(x0, smlp0, mask0, rope0)
        x1 = self._self_block(x1, smlp1, mask1, rope1)
        qk0, qk1 = split_heads(self.cross_qk(x0), self.heads), split_heads(self.cross_qk(x1), self.heads)
        v0, v1 = split_heads(self.cross_v(x0), self.heads), split_heads(self.cross_v(x1), self.heads)
        cross_attention = fast_cross_attention if fast else flash_cross_attention if flash_cross else shared_cross_attention
        m0, m1 = cross_attention(qk0, qk0, v0, qk1, qk1, v1, mask0, mask1)
        x0 = x0 + cmlp0(torch.cat([x0, self.cross_out(merge_heads(m0))], -1))
        x1 = x1 + cmlp1(torch.cat([x1, self.cross_out(merge_heads(m1))], -1))
        return x0, x1
