"""A SuperGlue-style reference matcher for speed comparisons (Sarlin et al., CVPR 2020), written the
way the official implementation computes: channels-first Conv1d layers with BatchNorm, keypoint encoder
3-32-64-128-256-C, 18 alternating self/cross attentional-propagation layers with 4-head einsum
attention, final projection, and 100 log-space Sinkhorn iterations with one dustbin score.

Random weights only (no SuperGlue weights are shipped or downloaded): it is a timing and memory
baseline for `samcli bench`, not a matcher to evaluate with. Same input and output dicts as `SAM`.
"""
from __future__ import annotations

import copy

import torch
from torch import nn

default_conf = {
    "input_dim": 256,  # SuperPoint descriptors
    "descriptor_dim": 256,
    "keypoint_encoder": [32, 64, 128, 256],
    "gnn_layers": ["self", "cross"] * 9,
    "num_heads": 4,
    "sinkhorn_iterations": 100,
    "match_threshold": 0.2,
}


def conv_mlp(channels: list[int], do_bn: bool = True) -> nn.Sequential:
    """Pointwise Conv1d MLP (BatchNorm + ReLU between layers, none after the last)."""
    layers = []
    for i in range(1, len(channels)):
        layers.append(nn.Conv1d(channels[i - 1], channels[i], kernel_size=1, bias=True))
        if i < len(channels) - 1:
            if do_bn:
                layers.append(nn.BatchNorm1d(channels[i]))
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def normalize_keypoints(kpts: torch.Tensor, image_size: torch.Tensor) -> torch.Tensor:
    """kpts [B, N, 2] pixels, image_size [B, 2] (W, H) -> centred, divided by 0.7 max(W, H)."""
    size = image_size.to(kpts)
    return (kpts - size[:, None] / 2) / (size.max(1).values * 0.7)[:, None, None]


class KeypointEncoder(nn.Module):
    def __init__(self, feature_dim: int, layers: list[int]):
        super().__init__()
        self.encoder = conv_mlp([3] + list(layers) + [feature_dim])
        nn.init.constant_(self.encoder[-1].bias, 0.0)

    def forward(self, kpts, scores):
        """kpts [B, N, 2], scores [B, N] -> [B, C, N]."""
        return self.encoder(torch.cat([kpts.transpose(1, 2), scores[:, None]], 1))


def attention(query, key, value):
    """[B, D, H, N] tensors -> [B, D, H, N] (einsum attention as in the official code)."""
    dim = query.shape[1]
    scores = torch.einsum("bdhn,bdhm->bhnm", query, key) / dim ** 0.5
    prob = torch.nn.functional.softmax(scores, dim=-1)
    return torch.einsum("bhnm,bdhm->bdhn", prob, value)


class MultiHeadedAttention(nn.Module):
    def __init__(self, num_heads: int, d_model: int):
        super().__init__()
        assert d_model % num_heads == 0
        self.dim, self.num_heads = d_model // num_heads, num_heads
        self.merge = nn.Conv1d(d_model, d_model, kernel_size=1)
        self.proj = nn.ModuleList([copy.deepcopy(self.merge) for _ in range(3)])

    def forward(self, query, key, value):
        B = query.shape[0]
        query, key, value = [layer(x).view(B, self.dim, self.num_heads, -1)
                             for layer, x in zip(self.proj, (query, key, value))]
        x = attention(query, key, value)
        return self.merge(x.contiguous().view(B, self.dim * self.num_heads, -1))


class AttentionalPropagation(nn.Module):
    def __init__(self, feature_dim: int, num_heads: int):
        super().__init__()
        self.attn = MultiHeadedAttention(num_heads, feature_dim)
        self.mlp = conv_mlp([feature_dim * 2, feature_dim * 2, feature_dim])
        nn.init.constant_(self.mlp[-1].bias, 0.0)

    def forward(self, x, source):
        return self.mlp(torch.cat([x, self.attn(x, source, source)], dim=1))


class AttentionalGNN(nn.Module):
    def __init__(self, feature_dim: int, layer_names: list[str], num_heads: int):
        super().__init__()
        self.layers = nn.ModuleList([AttentionalPropagation(feature_dim, num_heads) for _ in layer_names])
        self.names = list(layer_names)

    def forward(self, desc0, desc1):
        for layer, name in zip(self.layers, self.names):
            src0, src1 = (desc1, desc0) if name == "cross" else (desc0, desc1)
            delta0, delta1 = layer(desc0, src0), layer(desc1, src1)
            desc0, desc1 = desc0 + delta0, desc1 + delta1
        return desc0, desc1


def log_sinkhorn_iterations(Z, log_mu, log_nu, iters: int):
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(Z + v[:, None, :], dim=2)
        v = log_nu - torch.logsumexp(Z + u[:, :, None], dim=1)
    return Z + u[:, :, None] + v[:, None, :]


def log_optimal_transport(scores, alpha, iters: int):
    """SuperGlue's differentiable optimal transport in log space (one dustbin score alpha)."""
    b, m, n = scores.shape
    one = scores.new_tensor(1)
    ms, ns = (m * one).to(scores), (n * one).to(scores)
    bins0 = alpha.expand(b, m, 1)
    bins1 = alpha.expand(b, 1, n)
    alpha = alpha.expand(b, 1, 1)
    couplings = torch.cat([torch.cat([scores, bins0], -1), torch.cat([bins1, alpha], -1)], 1)
    norm = -(ms + ns).log()
    log_mu = torch.cat([norm.expand(m), ns.log()[None] + norm])
    log_nu = torch.cat([norm.expand(n), ms.log()[None] + norm])
    log_mu, log_nu = log_mu[None].expand(b, -1), log_nu[None].expand(b, -1)
    return log_sinkhorn_iterations(couplings, log_mu, log_nu, iters) - norm


class SuperGlueReference(nn.Module):
    """`SuperGlueReference(**overrides)(data)` -> matches0/1, matching_scores0/1, log_assignment."""

    default_conf = default_conf

    def __init__(self, conf: dict | None = None, **overrides):
        super().__init__()
        self.conf = conf = {**default_conf, **(conf or {}), **overrides}
        C = conf["descriptor_dim"]
        self.input_proj = nn.Conv1d(conf["input_dim"], C, 1) if conf["input_dim"] != C else nn.Identity()
        self.kenc = KeypointEncoder(C, conf["keypoint_encoder"])
        self.gnn = AttentionalGNN(C, conf["gnn_layers"], conf["num_heads"])
        self.final_proj = nn.Conv1d(C, C, kernel_size=1, bias=True)
        self.bin_score = nn.Parameter(torch.tensor(1.0))

    def forward(self, data: dict) -> dict:
        im0, im1 = data["image0"], data["image1"]
        desc0 = self.input_proj(im0["descriptors"].transpose(1, 2))
        desc1 = self.input_proj(im1["descriptors"].transpose(1, 2))
        B, M, N = desc0.shape[0], desc0.shape[2], desc1.shape[2]
        s0 = im0.get("scores", torch.ones(B, M, device=desc0.device))
        s1 = im1.get("scores", torch.ones(B, N, device=desc1.device))
        desc0 = desc0 + self.kenc(normalize_keypoints(im0["keypoints"], im0["image_size"]), s0)
        desc1 = desc1 + self.kenc(normalize_keypoints(im1["keypoints"], im1["image_size"]), s1)
        desc0, desc1 = self.gnn(desc0, desc1)
        mdesc0, mdesc1 = self.final_proj(desc0), self.final_proj(desc1)
        scores = torch.einsum("bdn,bdm->bnm", mdesc0, mdesc1) / self.conf["descriptor_dim"] ** 0.5
        scores = log_optimal_transport(scores, self.bin_score, self.conf["sinkhorn_iterations"])
        max0, max1 = scores[:, :-1, :-1].max(2), scores[:, :-1, :-1].max(1)
        indices0, indices1 = max0.indices, max1.indices
        mutual0 = torch.arange(M, device=scores.device)[None] == indices1.gather(1, indices0)
        mutual1 = torch.arange(N, device=scores.device)[None] == indices0.gather(1, indices1)
        zero = scores.new_tensor(0)
        mscores0 = torch.where(mutual0, max0.values.exp(), zero)
        mscores1 = torch.where(mutual1, mscores0.gather(1, indices1), zero)
        valid0 = mutual0 & (mscores0 > self.conf["match_threshold"])
        valid1 = mutual1 & valid0.gather(1, indices1)
        return {"matches0": torch.where(valid0, indices0, indices0.new_tensor(-1)),
                "matches1": torch.where(valid1, indices1, indices1.new_tensor(-1)),
                "matching_scores0": mscores0, "matching_scores1": mscores1, "log_assignment": scores}
