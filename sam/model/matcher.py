"""SAM: Scene-Aware feature Matching (Lu et al., ICCV 2023).

image tokens = wave-encoded descriptors -> + k selected group tokens -> L multi-level attention layers
-> token grouping (assign image tokens to groups) -> multi-level score -> Sinkhorn -> mutual matches.
"""
from __future__ import annotations

import contextlib
import math

import torch
from torch import nn

from ..precision import DTYPES, autocast_dtype
from .adaptive import ActiveTokens, AdaptiveHeads, confidence_threshold, points_to_keep, should_stop
from .attention import MultiLevelAttentionLayer, SequentialAttentionLayer
from .encoding import SHAPE_DIM, RotaryPositions, WavePositionEncoder, keypoint_shape, normalize_keypoints
from .grouping import GroupTokenSelection, TokenGrouping
from .losses import group_loss, match_loss, matchability_loss, token_confidence_loss
from .score import multi_level_scores
from .sinkhorn import exp_optimal_transport, log_optimal_transport

default_conf = {
    "input_dim": 256,            # descriptor size of the local features
    "descriptor_dim": 256,       # C
    "n_layers": 9,               # L
    "num_heads": 4,
    "num_groups": 2,             # k: overlap / non-overlap
    "match_threshold": 0.2,      # theta on exp(log P)
    "sinkhorn_iterations": 100,  # at inference
    "train_sinkhorn_iterations": None,  # None: same as inference
    "sinkhorn_tol": 0.0,         # > 0: stop early at inference once marginals converge
    "bidirectional": False,      # score both orders, S = (S(0,1) + S(1,0)^T) / 2: the same matches whichever image
                                 # comes first, at twice the network's cost (not in the paper; README "Pair augmentation")
    # inference only (eval mode without autograd); training takes train_sinkhorn_mode and fp32 unless autocast
    "fast_inference": True,      # flash / shared-exp attention, folded projections (same results)
    "sinkhorn_mode": "exp",      # exp: exp-domain iterations (same iterates) | log: the log-space reference
    "inference_dtype": "auto",   # auto (bf16 on AMX/AVX512-BF16 CPUs and CUDA, else fp32) | float32 | bfloat16 | float16
    "train_sinkhorn_mode": "exp",  # training: exp (exp-domain iterations, the reference's gradients) | log (reference)
    "train_cross_attention": "flash",  # training: flash (two fused calls, the reference's gradients) | shared (reference)
    "keypoint_norm": 0.7,
    "scale_ori": False,          # + SIFT's keypoint size and orientation (inputs scales, oris) in the wave encoder's
                                 # phase and the rotary angles, their weights zero at the start (LightGlue's
                                 # add_scale_ori; not in the paper)
    "rotary": False,             # + LightGlue's rotary encoding of relative positions in self-attention (not in
                                 # the paper; README "Attention that attends")
    "rotary_init_std": 1.4,      # W_r ~ N(0, std): LightGlue's N(0, 1) on its [-1, 1] coordinates, 1 / (2 * 0.7) larger here
    "layer_type": "joint",       # joint: the paper's layer, x + MLP([x | SA | CA]) with one QKV | sequential:
                                 # LightGlue's, a self- then a cross-attention block with their own projections
                                 # (not in the paper; README "A LightGlue start")
    # adaptive inference (LightGlue's early stopping and point pruning, sam.model.adaptive; not in the paper)
    "adaptive_heads": False,     # the per-layer token-confidence and matchability heads (copied from LightGlue)
    "depth_confidence": -1.0,    # > 0: stop once this fraction of keypoints is confident (LightGlue: 0.95); -1 off
    "width_confidence": -1.0,    # > 0: prune confident keypoints of matchability < 1 - this (LightGlue: 0.99)
    # ablation switches (paper Tables 3-5)
    "group_token": "selection",  # selection | random | learnable
    "pre_attention": True,
    "spatial_mlp": True,
    "channel_mlp": True,
    "hard_assignment": True,     # False: soft assignment
    "group_score": True,         # False: point-level score only (the SuperGlue-like baseline)
    "separate_mlps": True,       # MLP_s / MLP_t with separate weights
    "gumbel_tau": 1.0,
    # initialisation and loss
    "alpha_init": 1.0,           # point-score scale (learned in log space)
    "beta_init": 1.0,            # group-score weight
    "dustbin_init": 1.0,
    "nn_init": False,            # start at NN: orthogonal projections, zero residual branches
    "qk_init_gain": 0.0,         # > 0: Q and K of every layer start as one orthogonal matrix x gain, so attention starts
                                 # as soft retrieval by descriptor similarity (logits ~ gain^2 cos / (H sqrt(d)));
                                 # 0: torch's init, whose logits on unit-norm descriptors are ~0.02: uniform attention
    "lambda_group": 1.0,         # weight of Loss_g
    "deep_supervision": False,   # training: the loss after every layer too, SAM's head (grouping, score, optimal
                                 # transport) shared by all layers, averaged; with adaptive_heads the confidence and
                                 # matchability heads learn from it (LightGlue's; not in the paper): what early
                                 # stopping (depth_confidence) needs, since it runs the head on a middle layer's tokens
}


SINKHORN_MODES = ("exp", "log")
CROSS_ATTENTION_MODES = ("flash", "shared")
INFERENCE_DTYPES = ("auto", *DTYPES)
LAYER_TYPES = {"joint": MultiLevelAttentionLayer, "sequential": SequentialAttentionLayer}


def filter_matches(log_p: torch.Tensor, threshold: float, mask0=None, mask1=None):
    """Mutual argmax with exp(score) > threshold. log_p [B, M+1, N+1] ->
    matches0 [B, M], matches1 [B, N] (-1 unmatched), matching_scores0 [B, M], matching_scores1 [B, N]."""
    B, M1, N1 = log_p.shape
    M, N = M1 - 1, N1 - 1
    dev = log_p.device
    if M == 0 or N == 0:
        return (torch.full((B, M), -1, dtype=torch.long, device=dev), torch.full((B, N), -1, dtype=torch.long, device=dev),
                log_p.new_zeros(B, M), log_p.new_zeros(B, N))
    scores = log_p[:, :M, :N]
    max0, max1 = scores.max(2), scores.max(1)
    idx0, idx1 = max0.indices, max1.indices
    mutual0 = torch.arange(M, device=dev)[None] == idx1.gather(1, idx0)
    mutual1 = torch.arange(N, device=dev)[None] == idx0.gather(1, idx1)
    mscores0 = torch.where(mutual0, max0.values.exp(), log_p.new_zeros(()))
    mscores1 = torch.where(mutual1, mscores0.gather(1, idx1), log_p.new_zeros(()))
    valid0 = mutual0 & (mscores0 > threshold)
    if mask0 is not None:
        valid0 = valid0 & mask0
    valid1 = mutual1 & valid0.gather(1, idx1)
    if mask1 is not None:
        valid1 = valid1 & mask1
    matches0 = torch.where(valid0, idx0, torch.full_like(idx0, -1))
    matches1 = torch.where(valid1, idx1, torch.full_like(idx1, -1))
    return matches0, matches1, torch.where(valid0, mscores0, 0.0), torch.where(valid1, mscores1, 0.0)


class SAM(nn.Module):
    """The matcher. `SAM(**overrides)` or `SAM(conf_dict)`; forward takes and returns dicts (see `forward`)."""

    default_conf = default_conf

    def __init__(self, conf: dict | None = None, **overrides):
        super().__init__()
        conf = {**default_conf, **(conf or {}), **overrides}
        unknown = set(conf) - set(default_conf)
        if unknown:
            raise ValueError(f"unknown SAM config keys: {', '.join(sorted(unknown))}")
        for key in ("sinkhorn_mode", "train_sinkhorn_mode"):
            if conf[key] not in SINKHORN_MODES:
                raise ValueError(f"{key} must be one of {SINKHORN_MODES}, not {conf[key]!r}")
        if conf["train_cross_attention"] not in CROSS_ATTENTION_MODES:
            raise ValueError(f"train_cross_attention must be one of {CROSS_ATTENTION_MODES}, not {conf['train_cross_attention']!r}")
        if conf["inference_dtype"] not in INFERENCE_DTYPES:
            raise ValueError(f"inference_dtype must be one of {tuple(INFERENCE_DTYPES)}, not {conf['inference_dtype']!r}")
        if conf["layer_type"] not in LAYER_TYPES:
            raise ValueError(f"layer_type must be one of {tuple(LAYER_TYPES)}, not {conf['layer_type']!r}")
        if (conf["depth_confidence"] > 0 or conf["width_confidence"] > 0) and not conf["adaptive_heads"]:
            raise ValueError("depth_confidence / width_confidence need adaptive_heads (weights with LightGlue's heads)")
        if conf["width_confidence"] > 0 and conf["bidirectional"]:
            raise ValueError("width_confidence (point pruning) and bidirectional cannot be combined")
        self.conf = conf
        C, k, H = conf["descriptor_dim"], conf["num_groups"], conf["num_heads"]
        if C % H:
            raise ValueError(f"descriptor_dim {C} must be divisible by num_heads {H}")
        self.input_proj = nn.Linear(conf["input_dim"], C) if conf["input_dim"] != C else nn.Identity()
        shape_dim = SHAPE_DIM if conf["scale_ori"] else 0
        self.posenc = WavePositionEncoder(C, shape_dim)
        self.group_selection = GroupTokenSelection(C, k, conf["group_token"])
        layer = LAYER_TYPES[conf["layer_type"]]
        self.layers = nn.ModuleList([layer(C, H, conf["separate_mlps"]) for _ in range(conf["n_layers"])])
        self.grouping = TokenGrouping(C, k, H, conf["pre_attention"], conf["spatial_mlp"], conf["channel_mlp"],
                                      conf["hard_assignment"], conf["gumbel_tau"])
        self.final_proj = nn.Linear(C, C)
        self.group_proj = nn.Linear(C, C)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(conf["alpha_init"])))
        self.beta = nn.Parameter(torch.tensor(float(conf["beta_init"])))
        self.dustbin = nn.Parameter(torch.tensor(float(conf["dustbin_init"])))
        if conf["nn_init"]:
            self._init_as_nearest_neighbour()
        if conf["qk_init_gain"]:
            self._init_attention_as_retrieval(conf["qk_init_gain"])
        # drawn last, so that every other tensor is what the same seed gives without it (a clean comparison)
        self.rotary = RotaryPositions(C // H, conf["rotary_init_std"], shape_dim) if conf["rotary"] else None
        self.adaptive = AdaptiveHeads(C, conf["n_layers"]) if conf["adaptive_heads"] else None

    def _init_as_nearest_neighbour(self):
        """Residual branches start at zero and projections orthogonal, so S^f starts as the descriptor
        dot product (times alpha): the untrained model is already a soft mutual nearest neighbour."""
        for lin in [self.final_proj] + ([self.input_proj] if isinstance(self.input_proj, nn.Linear) else []):
            nn.init.orthogonal_(lin.weight)
            nn.init.zeros_(lin.bias)
        last_layers = [self.posenc.merge[-1]] + [mlp[-1] for layer in self.layers for mlp in layer.mlps]
        for lin in last_layers:
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def _init_attention_as_retrieval(self, gain: float):
        """Q = K = gain * (one orthogonal matrix) per layer: q_i . k_j is gain^2 times the descriptors' dot product
        per head, so self- and cross-attention start peaked on similar descriptors instead of uniform (README
        "Attention that attends")."""
        C = self.conf["descriptor_dim"]
        for layer in self.layers:
            layer.init_attention_as_retrieval(nn.init.orthogonal_(torch.empty(C, C)) * gain)

    # ---------------------------------------------------------------- helpers
    def _encode(self, image: dict):
        kpts = image["keypoints"]
        B, M, _ = kpts.shape
        desc = image["descriptors"]
        if desc.shape[-1] != self.conf["input_dim"]:
            raise ValueError(f"descriptors have dimension {desc.shape[-1]}, the model expects {self.conf['input_dim']}")
        scores = image.get("scores")
        scores = torch.ones(B, M, device=kpts.device, dtype=kpts.dtype) if scores is None else scores.to(kpts)
        size = image.get("image_size")
        if size is None:  # no size given: the keypoints' bounding box
            size = (kpts.amax(1) + 1).clamp(min=1) if M > 0 else kpts.new_ones(B, 2)
        mask = image.get("mask")
        kn = normalize_keypoints(kpts, size, self.conf["keypoint_norm"])
        shape = None
        if self.conf["scale_ori"]:
            if image.get("scales") is None or image.get("oris") is None:
                raise ValueError("these weights take keypoint scales and orientations (model.scale_ori: SIFT's) and the "
                                 "features have none: extract SIFT features again (pair files written before 2026-12-20 "
                                 "lack them; sam.data.prepare.add_scale_ori completes one)")
            shape = keypoint_shape(image["scales"].float(), image["oris"].float(), size.float(), self.conf["keypoint_norm"])
        # fp32, not bf16: descriptors differ in their low bits, and the wave encoder's phases and the rotary angles are
        # several radians; with the encoder in bf16 SAM-RootSIFT r4 kept 98.6 % of its fp32 graf matches, 99.3 % without
        with torch.autocast(kpts.device.type, enabled=False):
            x = self.input_proj(desc.to(kpts).float())
            f = self.posenc(x, kn.float(), scores.float(), mask, shape)
            rope = None if self.rotary is None else self.rotary(kn.float(), self.conf["num_groups"], shape)
        return f, mask, rope

    @staticmethod
    def _token_mask(mask, B, k, device):
        if mask is None:
            return None
        return torch.cat([mask, torch.ones(B, k, dtype=torch.bool, device=device)], 1)

    # ---------------------------------------------------------------- forward
    def forward(self, data: dict) -> dict:
        """data: {"image0": {...}, "image1": {...}}, each with
            keypoints [B, M, 2] pixels · descriptors [B, M, input_dim] · scores [B, M] (optional)
            image_size [B, 2] (W, H) (optional) · mask [B, M] bool, True = real keypoint (optional)
            scales [B, M] pixels, oris [B, M] radians (SIFT's; needed with scale_ori, ignored otherwise).
        Returns matches0 [B, M] / matches1 [B, N] (-1 unmatched), matching_scores0/1,
            log_assignment [B, M+1, N+1], group_probs0 [B, M, k] / group_probs1, groups0 [B, M] / groups1,
            log_group_probs0/1 (for the loss), group_tokens0/1 [B, k, C], stop (layers run: fewer with
            depth_confidence), kept0 [B, M] / kept1 [B, N] (with width_confidence on one pair: not pruned);
            in training with deep_supervision, "layers": one dict per layer but the last (log_assignment,
            log_group_probs0/1, tokens0 [B, M, C] / tokens1: that layer's image tokens).
        """
        inference = not self.training and not torch.is_grad_enabled()
        fast = inference and self.conf["fast_inference"]
        dev = data["image0"]["keypoints"].device.type
        if fast:
            dtype = autocast_dtype(self.conf["inference_dtype"], dev)
            precision = torch.autocast(dev, dtype=dtype, enabled=dtype != torch.float32)
        else:  # training and the reference path: the caller's autocast (train.bf16) applies, none by default
            precision = contextlib.nullcontext()
        with precision:
            scores, parts = self._network(data, fast)
            if self.conf["bidirectional"]:
                # each order's scores carry its own group term; the returned group outputs are the given order's
                reverse, reverse_parts = self._network({"image0": data["image1"], "image1": data["image0"]}, fast)
                scores = 0.5 * (scores + reverse.transpose(1, 2))
                for layer, back in zip(parts.get("layers", []), reverse_parts.get("layers", [])):
                    layer["scores"] = 0.5 * (layer["scores"] + back["scores"].transpose(1, 2))
        mask0, mask1 = data["image0"].get("mask"), data["image1"].get("mask")
        if "kept0" in parts:  # pruned keypoints take no part in the assignment: unmatched
            mask0 = parts["kept0"] if mask0 is None else mask0 & parts["kept0"]
            mask1 = parts["kept1"] if mask1 is None else mask1 & parts["kept1"]
        iters = self.conf["sinkhorn_iterations"]
        if self.training and self.conf["train_sinkhorn_iterations"]:
            iters = self.conf["train_sinkhorn_iterations"]
        tol = 0.0 if self.training else self.conf["sinkhorn_tol"]
        if torch.is_grad_enabled():
            mode = self.conf["train_sinkhorn_mode"]
        else:
            mode = self.conf["sinkhorn_mode"] if fast else "log"
        transport = exp_optimal_transport if mode == "exp" else log_optimal_transport
        with torch.autocast(scores.device.type, enabled=False):  # optimal transport always in fp32
            log_p = transport(scores.float(), self.dustbin.float(), iters, mask0, mask1, tol)
            for layer in parts.get("layers", []):
                layer["log_assignment"] = transport(layer.pop("scores").float(), self.dustbin.float(), iters, mask0,
                                                    mask1, tol)
        m0, m1, s0, s1 = filter_matches(log_p, self.conf["match_threshold"], mask0, mask1)
        return {"matches0": m0, "matches1": m1, "matching_scores0": s0, "matching_scores1": s1,
                "log_assignment": log_p, **parts}

    def _network(self, data: dict, fast: bool):
        """Everything before optimal transport: scores [B, M, N] and the group outputs."""
        f0, mask0, rope0 = self._encode(data["image0"])
        f1, mask1, rope1 = self._encode(data["image1"])
        B, M, _ = f0.shape
        N = f1.shape[1]
        k = self.conf["num_groups"]
        g0 = self.group_selection(f0, mask0)
        g1 = self.group_selection(f1, mask1)
        x0, x1 = torch.cat([f0, g0], 1), torch.cat([f1, g1], 1)
        tmask0, tmask1 = self._token_mask(mask0, B, k, f0.device), self._token_mask(mask1, B, k, f1.device)
        flash_cross = torch.is_grad_enabled() and self.conf["train_cross_attention"] == "flash"
        adaptive = fast and self.adaptive is not None and max(self.conf["depth_confidence"], self.conf["width_confidence"]) > 0
        extra = {"stop": len(self.layers)}  # layers run
        if adaptive:
            f0, g0, f1, g1, extra = self._adaptive_layers(x0, x1, tmask0, tmask1, rope0, rope1, M, N)
            if "kept0" in extra:  # pruned keypoints do not shape the groups either
                mask0 = extra["kept0"] if mask0 is None else mask0 & extra["kept0"]
                mask1 = extra["kept1"] if mask1 is None else mask1 & extra["kept1"]
        else:
            deep = self.training and self.conf["deep_supervision"]
            layers = []  # deep supervision: every layer's output but the last's, through the same head
            for i, layer in enumerate(self.layers):
                x0, x1 = layer(x0, x1, tmask0, tmask1, fast=fast, flash_cross=flash_cross, rope0=rope0, rope1=rope1)
                if deep and i < len(self.layers) - 1:
                    scores, head = self._head(x0[:, :M], x0[:, M:], x1[:, :N], x1[:, N:], mask0, mask1)
                    layers.append({"scores": scores, "log_group_probs0": head["log_group_probs0"],
                                   "log_group_probs1": head["log_group_probs1"],
                                   "tokens0": x0[:, :M], "tokens1": x1[:, :N]})
            if deep:
                extra["layers"] = layers
            f0, g0 = x0[:, :M], x0[:, M:]
            f1, g1 = x1[:, :N], x1[:, N:]
        scores, head = self._head(f0, g0, f1, g1, mask0, mask1)
        return scores, {**head, **extra}

    def _head(self, f0, g0, f1, g1, mask0, mask1):
        """Token grouping and the multi-level score of image tokens f0 [B, M, C] / f1 [B, N, C] and group tokens
        g0 / g1 [B, k, C] -> scores [B, M, N] and the group outputs."""
        B, M, N = f0.shape[0], f0.shape[1], f1.shape[1]
        g0, probs0, logp0, _ = self.grouping(f0, g0, mask0)
        g1, probs1, logp1, _ = self.grouping(f1, g1, mask1)

        # Scores in fp32 even under autocast: alpha scales cosines to hundreds, where bf16's 8-bit mantissa
        # would round them by whole units (the assignment's margins).
        with torch.autocast(f0.device.type, enabled=False):
            f0, f1, g0, g1, probs0, probs1 = (t.float() for t in (f0, f1, g0, g1, probs0, probs1))
            alpha = self.log_alpha.exp()
            if self.conf["group_score"]:
                scores = multi_level_scores(self.final_proj(f0), self.final_proj(f1), self.group_proj(g0),
                                            self.group_proj(g1), probs0, probs1, alpha, self.beta)
            else:
                scores = multi_level_scores(self.final_proj(f0), self.final_proj(f1), alpha=alpha)
        return scores, {
            "group_probs0": probs0, "group_probs1": probs1,
            "log_group_probs0": logp0, "log_group_probs1": logp1,
            "groups0": probs0.argmax(-1) if M else torch.zeros(B, 0, dtype=torch.long, device=f0.device),
            "groups1": probs1.argmax(-1) if N else torch.zeros(B, 0, dtype=torch.long, device=f1.device),
            "group_tokens0": g0, "group_tokens1": g1,
        }

    def _adaptive_layers(self, x0, x1, tmask0, tmask1, rope0, rope1, M: int, N: int):
        """The layers with early stopping and point pruning (sam.model.adaptive), inference fast path only.
        x0 [B, M + k, C], x1 [B, N + k, C] -> image tokens f0 [B, M, C], group tokens g0 [B, k, C], f1, g1 and
        {"stop": layers run, "kept0" [B, M] / "kept1" [B, N] bool: not pruned (with width_confidence on)}."""
        depth, width = self.conf["depth_confidence"], self.conf["width_confidence"]
        n_layers = len(self.layers)
        active0, active1 = ActiveTokens(x0, M), ActiveTokens(x1, N)
        for i, layer in enumerate(self.layers):
            x0, x1 = layer(x0, x1, tmask0, tmask1, fast=True, rope0=rope0, rope1=rope1)
            m, n = len(active0.index), len(active1.index)
            if i == n_layers - 1 or m == 0 or n == 0:
                break
            threshold = confidence_threshold(i, n_layers)
            f0, f1 = active0.active(x0), active1.active(x1)
            c0, c1 = self.adaptive.confidence(i, f0), self.adaptive.confidence(i, f1)
            valid0, valid1 = (None if t is None else t[:, :c] for t, c in ((tmask0, m), (tmask1, n)))
            if depth > 0 and should_stop(c0, c1, threshold, depth, valid0, valid1):
                break
            if width > 0:
                keep0 = points_to_keep(c0, self.adaptive.matchable(i, f0), threshold, width)
                keep1 = points_to_keep(c1, self.adaptive.matchable(i, f1), threshold, width)
                if not keep0.all():
                    x0, tmask0, rope0 = active0.prune(x0, keep0, tmask0, rope0)
                if not keep1.all():
                    x1, tmask1, rope1 = active1.prune(x1, keep1, tmask1, rope1)
        f0, g0, kept0 = active0.finish(x0)
        f1, g1, kept1 = active1.finish(x1)
        return f0, g0, f1, g1, {"stop": i + 1, **({"kept0": kept0, "kept1": kept1} if width > 0 else {})}

    def loss(self, pred: dict, data: dict) -> dict:
        """Loss_m + lambda_g Loss_g per pair. data: gt_matches0 [B, M], gt_matches1 [B, N]
        (index, -1 unmatched, -2 ignored). -> {"total", "match", "group"} each [B], the last layer's.

        With pred["layers"] (deep supervision) "total" is the mean of every layer's Loss_m + lambda_g Loss_g, as
        LightGlue weighs its layers (gamma 1), + "adaptive" (with adaptive_heads: the confidence and matchability
        heads' BCE, averaged over the middle layers; it reaches the heads only); "layer_match" [L - 1, B] is each
        middle layer's Loss_m."""
        gt0, gt1 = data["gt_matches0"].long(), data["gt_matches1"].long()
        lm = match_loss(pred["log_assignment"], gt0, gt1)
        lg = group_loss(pred["log_group_probs0"], pred["log_group_probs1"], gt0, gt1)
        out = {"total": lm + self.conf["lambda_group"] * lg, "match": lm, "group": lg}
        layers = pred.get("layers") or []
        if not layers:
            return out
        layer_match = torch.stack([match_loss(layer["log_assignment"], gt0, gt1) for layer in layers])
        layer_group = torch.stack([group_loss(layer["log_group_probs0"], layer["log_group_probs1"], gt0, gt1)
                                   for layer in layers])
        out["total"] = (out["total"] + (layer_match + self.conf["lambda_group"] * layer_group).sum(0)) / (len(layers) + 1)
        out["layer_match"] = layer_match
        if self.adaptive is not None:  # the heads read detached tokens: this loss reaches them only
            valid0, valid1 = gt0 != -2, gt1 != -2  # the keypoints the match loss sees (padding is -2 when masked)
            final = pred["log_assignment"].detach()
            heads = torch.stack([
                token_confidence_loss(self.adaptive.confidence_logits(i, layer["tokens0"].detach()),
                                      self.adaptive.confidence_logits(i, layer["tokens1"].detach()),
                                      layer["log_assignment"].detach(), final, valid0, valid1)
                + matchability_loss(self.adaptive.matchable_logits(i, layer["tokens0"].detach()),
                                    self.adaptive.matchable_logits(i, layer["tokens1"].detach()),
                                    pred["matches0"], pred["matches1"], valid0, valid1)
                for i, layer in enumerate(layers)])
            out["adaptive"] = heads.mean(0)
            out["total"] = out["total"] + out["adaptive"]
        return out
