"""The feature extractors as ONNX graphs: gray image [1, 1, H, W] float in [0, 1] (H, W dynamic) -> keypoints [K, 2]
(x, y) pixels of that image, scores [K], descriptors [K, D], strongest first: what `extractor.extract(gray)` gives
for an image of that size (the caller resizes: sam.matching.Matcher.extract does that in PyTorch / OpenCV).

- ALIKED (sam.features.aliked, kornia's network): the deformable convolutions are kornia's pure-PyTorch ones (one
  GridSample per layer) and export as they are; the reference DKD's NMS is max-pools, its candidate selection is
  written here without Python branches (`aliked_candidates`: threshold mode's fallback to the mean score a `where`,
  the cap of n_limit a top-k over the candidates padded to n_limit), then the soft-argmax and the SDDH descriptor
  head as in the eager code.
- SuperPoint (sam.features.superpoint): the network, softmax / depth-to-space, NMS, the border and threshold test,
  then the top-k (`superpoint_candidates`) and the bilinear descriptor sampling.
RootSIFT is OpenCV's and has no graph.
"""
from __future__ import annotations

import time

import torch
import torch.nn.functional as F
from torch import nn

FEATURE_OUTPUTS = ("keypoints", "scores", "descriptors")
EXPORTABLE = ("aliked", "superpoint")


def check_exportable(features: str, superpoint_weights=None) -> None:
    if features not in EXPORTABLE:
        raise ValueError(f"features '{features}' have no ONNX graph (RootSIFT / SIFT are OpenCV's): only "
                         f"{', '.join(EXPORTABLE)}")
    if features == "superpoint" and not superpoint_weights:
        raise ValueError("exporting SuperPoint needs --superpoint-weights PATH (the MagicLeap superpoint_v1.pth)")


def descending(scores: torch.Tensor) -> torch.Tensor:
    """The stable descending argsort of `scores` [K] as a top-k of all K (ONNX TopK puts the lower index first among
    equal values: the order of a stable sort; the exporter has no stable sort)."""
    return scores.topk(scores.shape[0]).indices


def capped_top(scores: torch.Tensor, cap: int) -> torch.Tensor:
    """Indices of the (at most) `cap` largest of `scores` [K], strongest first, for any K >= 0: top-k over the scores
    padded with -inf to `cap` entries, the padding dropped."""
    padded = torch.cat([scores, scores.new_full((cap,), float("-inf"))])
    top = padded.topk(cap)
    return top.indices[(top.values > float("-inf")).nonzero()[:, 0]]


def aliked_candidates(score_map: torch.Tensor, radius: int, top_k: int, scores_th: float, n_limit: int):
    """sam.features.aliked.reference_candidates as a graph: flat indices of the kept positions of a [1, 1, H, W] map
    (the same set; ordered strongest first here, the eager order is raster in threshold mode, which the extractor's
    final sort by score removes)."""
    from ..features.base import simple_nms

    nms = simple_nms(score_map, radius)
    _, _, H, W = nms.shape
    ys = torch.arange(H, device=nms.device)[:, None]
    xs = torch.arange(W, device=nms.device)[None, :]
    inner = (ys >= radius) & (ys < H - radius) & (xs >= radius) & (xs < W - radius)
    nms = torch.where(inner[None, None], nms, torch.zeros_like(nms)).reshape(-1)
    if top_k > 0:
        return nms.topk(top_k).indices
    mean = score_map.reshape(-1).mean()
    if scores_th > 0:
        mask = nms > scores_th
        mask = mask | (~mask.any() & (nms > mean))  # none above the threshold: above the mean (no Where on bool)
    else:
        mask = nms > mean
    indices = mask.nonzero()[:, 0]
    return indices.index_select(0, capped_top(score_map.reshape(-1).index_select(0, indices), n_limit))


def _size_minus_one(image: torch.Tensor) -> torch.Tensor:
    """(W - 1, H - 1) of a [.., H, W] tensor as a float tensor computed in the graph (a count of ones), so that the
    exporter never turns the dynamic size into a constant."""
    return torch.stack([torch.ones_like(image[0, 0, 0, :]).sum() - 1, torch.ones_like(image[0, 0, :, 0]).sum() - 1])


def soft_argmax(score_map: torch.Tensor, indices: torch.Tensor, radius: int, temperature: float):
    """sam.features.aliked.soft_argmax_keypoints as a graph (the same arithmetic, the size from `_size_minus_one`)."""
    w = score_map.shape[3]
    k = 2 * radius + 1
    x = torch.linspace(-radius, radius, k, device=score_map.device)
    hw_grid = torch.stack(torch.meshgrid([x, x], indexing="ij")).view(2, -1).t()[:, [1, 0]].to(score_map)
    patches = F.unfold(score_map, kernel_size=k, padding=radius)[0].t()
    patch_scores = patches.index_select(0, indices)
    row = torch.div(indices, w, rounding_mode="floor")
    xy_nms = torch.stack([indices - row * w, row], dim=1)  # (x, y); `%` by the dynamic width does not export
    max_v = patch_scores.max(dim=1).values[:, None]
    x_exp = ((patch_scores - max_v) / temperature).exp()
    xy_residual = x_exp @ hw_grid / x_exp.sum(dim=1)[:, None]
    wh = _size_minus_one(score_map)
    keypoints = (xy_nms + xy_residual) / wh * 2 - 1
    scores = F.grid_sample(score_map[0][None], keypoints.view(1, 1, -1, 2), mode="bilinear", align_corners=True)[0, 0, 0]
    return keypoints, scores


def sddh_descriptors(head, x: torch.Tensor, kpts: torch.Tensor) -> torch.Tensor:
    """kornia's SDDH.forward (ALIKED's descriptor head) for one image as a graph: x [1, C, H, W], keypoints [K, 2]
    in [-1, 1] -> descriptors [K, C]. The eager head takes len(keypoints) as a Python int; here every reshape
    infers K."""
    _, c, h, w = x.shape
    xi = x[0]
    wh = _size_minus_one(x)[None]  # [1, 2]
    max_offset = torch.maximum(wh[0, 0], wh[0, 1]).add(1) / 4.0
    conv_offset, gate, conv_offset_1x1 = head.offset_conv
    kwh = (kpts / 2 + 0.5) * wh
    ps = head.kernel_size
    corners = kwh.long()
    if ps > 1:  # kornia's get_patches: ps x ps windows, clamped into the map
        corner = (corners - ps / 2 + 1).long()
        cx = torch.minimum(corner[:, 0].clamp(min=0), (wh[0, 0] - ps).long())
        cy = torch.minimum(corner[:, 1].clamp(min=0), (wh[0, 1] - ps).long())
        ar = torch.arange(ps, device=x.device)
        flat = (cy[:, None, None] + ar[None, :, None]) * w + (cx[:, None, None] + ar[None, None, :])  # [K, ps, ps]
        patch = xi.reshape(c, -1)[:, flat.reshape(-1)].reshape(c, -1, ps, ps).permute(1, 0, 2, 3)
    else:
        patch = xi.reshape(c, -1)[:, corners[:, 1] * w + corners[:, 0]].t()[:, :, None, None]
    offset = gate(F.linear(patch.flatten(1), conv_offset.weight.flatten(1), conv_offset.bias)[:, :, None, None]).flatten(1)
    offset = F.linear(offset, conv_offset_1x1.weight.flatten(1), conv_offset_1x1.bias)
    offset = torch.minimum(torch.maximum(offset, -max_offset), max_offset)
    if head.mask:
        offset = offset.view(-1, 3, head.n_pos).permute(0, 2, 1)
        mask_w = torch.sigmoid(offset[:, :, -1])
        offset = offset[:, :, :-1]
    else:
        offset = offset.view(-1, 2, head.n_pos).permute(0, 2, 1)
        mask_w = None
    pos = kwh.unsqueeze(1) + offset
    pos = (2.0 * pos / wh[None] - 1).reshape(1, -1, 1, 2)
    features = F.grid_sample(xi.unsqueeze(0), pos, mode="bilinear", align_corners=True)
    features = features.reshape(c, -1, head.n_pos).permute(1, 2, 0)
    if mask_w is not None:
        features = features * mask_w[:, :, None]
    features = torch.selu(F.linear(features, head.sf_conv.weight.flatten(1), head.sf_conv.bias))
    if not head.conv2d:
        descs = features.flatten(1) @ head.agg_weights.flatten(0, 1)
    else:
        descs = F.linear(features.transpose(1, 2).flatten(1), head.convM.weight.flatten(1))
    return F.normalize(descs, p=2.0, dim=1)


class AlikedGraph(nn.Module):
    """ALIKEDExtractor.extract (detection "reference") as a graph."""

    def __init__(self, extractor):
        super().__init__()
        if extractor.detection != "reference":
            raise ValueError("only the reference detection of ALIKED is exported")
        self.net, self.ex = extractor.net, extractor

    def forward(self, image):
        from ..features.aliked import SOFT_ARGMAX_TEMPERATURE

        ex = self.ex
        _, _, h, w = image.shape
        feature_map, score_map = self.net.extract_dense_map(image.expand(1, 3, h, w))
        indices = aliked_candidates(score_map, ex.nms_radius, ex.top_k, ex.detection_threshold, ex.n_limit)
        kpts, scores = soft_argmax(score_map, indices, ex.nms_radius, SOFT_ARGMAX_TEMPERATURE)
        order = descending(scores)
        kn, scores = kpts[order], scores[order]
        desc = sddh_descriptors(self.net.desc_head, feature_map, kn)
        return (kn + 1) / 2 * _size_minus_one(image), scores, desc


def superpoint_candidates(scores: torch.Tensor, threshold: float, border: int, max_keypoints: int):
    """sam.features.superpoint.select_keypoints as a graph: scores [H, W] after NMS -> (keypoints [K, 2], scores
    [K]) strongest first."""
    H, W = scores.shape
    ys = torch.arange(H, device=scores.device)[:, None]
    xs = torch.arange(W, device=scores.device)[None, :]
    valid = scores > threshold
    if border > 0:
        valid = valid & (ys >= border) & (ys < H - border) & (xs >= border) & (xs < W - border)
    flat = valid.reshape(-1).nonzero()[:, 0]
    s = scores.reshape(-1).index_select(0, flat)
    cap = max_keypoints if max_keypoints > 0 else H * W
    order = capped_top(s, cap) if max_keypoints > 0 else descending(s)
    flat, s = flat.index_select(0, order), s.index_select(0, order)
    row = torch.div(flat, W, rounding_mode="floor")
    kpts = torch.stack([flat - row * W, row], -1).to(scores.dtype)
    return kpts, s


class SuperPointGraph(nn.Module):
    """SuperPointExtractor.extract as a graph."""

    def __init__(self, extractor):
        super().__init__()
        self.net, self.ex = extractor.net, extractor

    def forward(self, image):
        from ..features.superpoint import dense_scores, sample_descriptors, simple_nms

        ex = self.ex
        semi, desc = self.net(image)
        scores = simple_nms(dense_scores(semi), ex.nms_radius)[0]
        kpts, s = superpoint_candidates(scores, ex.keypoint_threshold, ex.remove_borders, ex.max_keypoints)
        return kpts, s, sample_descriptors(kpts, desc)


def build_graph(features: str, max_keypoints: int, detection_threshold=None, superpoint_weights=None):
    """(graph module, extractor) of `features` with the extractor's settings."""
    from ..features import build_extractor

    check_exportable(features, superpoint_weights)
    ex = build_extractor(features, max_keypoints, str(superpoint_weights) if superpoint_weights else None,
                         detection_threshold)
    return (AlikedGraph(ex) if features == "aliked" else SuperPointGraph(ex)).eval(), ex


def export_features(features: str, out, max_keypoints: int = 2048, detection_threshold=None, superpoint_weights=None,
                    progress=None, example_size=(320, 240)) -> dict:
    """Export the `features` extractor (aliked | superpoint) to the ONNX file `out` (H, W dynamic; metadata:
    sam.features, sam.max_keypoints, sam.detection_threshold, sam.outputs)."""
    from ..features import detection_threshold_setting
    from .export import export_graph, require_onnx, save_model

    require_onnx("onnx", "onnxscript")
    graph, ex = build_graph(features, max_keypoints, detection_threshold, superpoint_weights)
    say = progress or (lambda text: None)
    say(f"exporting {features} (image [1, 1, H, W] -> up to {max_keypoints} keypoints)")
    t = time.perf_counter()
    g = torch.Generator().manual_seed(0)
    w, h = example_size
    image = torch.rand(1, 1, h, w, generator=g)
    H, W = torch.export.Dim("H", min=64, max=4096), torch.export.Dim("W", min=64, max=4096)
    proto = export_graph(graph, (image,), ["image"], FEATURE_OUTPUTS, {"image": {2: H, 3: W}})
    threshold = detection_threshold_setting(ex)[1]
    meta = {"sam.features": features, "sam.max_keypoints": str(max_keypoints), "sam.detection_threshold": str(threshold),
            "sam.inputs": "image", "sam.outputs": ",".join(FEATURE_OUTPUTS),
            "sam.input_layout": "gray [1, 1, H, W] float32 in [0, 1] (uint8 / 255), H and W >= 64"}
    save_model(proto, out, meta)
    return {"path": out, "seconds": time.perf_counter() - t, "metadata": meta}
