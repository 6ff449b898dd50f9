"""SuperPoint (DeTone et al., CVPRW 2018) with MagicLeap's `superpoint_v1.pth` state-dict layout.

The network is the one of SuperGlue's reference implementation: a VGG-style encoder (conv1a..conv4b, three
2x2 max-pools, so 1/8 resolution), a detector head (convPa, convPb: 64 cells + 1 "no keypoint" dustbin)
and a descriptor head (convDa, convDb: 256-d). Post-processing: softmax over the 65 channels, dustbin
dropped, depth-to-space to full resolution, NMS, border removal, top-K by score, descriptors sampled
bilinearly from the coarse map and L2-normalised.

Weights come only from a path the user gives, loaded with `torch.load(weights_only=True)`; nothing is
downloaded.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .base import Features, NetworkExtractor, image_key, simple_nms
from ..io.weights import torch_load_tensors

CELL = 8           # output stride of the encoder
DESCRIPTOR_DIM = 256


class SuperPointNet(nn.Module):
    """MagicLeap's SuperPointNet. forward(image [B, 1, H, W] in [0, 1]) ->
    (semi [B, 65, H/8, W/8] detector logits, desc [B, 256, H/8, W/8] L2-normalised coarse descriptors)."""

    def __init__(self):
        super().__init__()
        c1, c2, c3, c4, c5, d1 = 64, 64, 128, 128, 256, DESCRIPTOR_DIM
        conv3 = lambda i, o: nn.Conv2d(i, o, kernel_size=3, stride=1, padding=1)  # noqa: E731
        self.conv1a, self.conv1b = conv3(1, c1), conv3(c1, c1)
        self.conv2a, self.conv2b = conv3(c1, c2), conv3(c2, c2)
        self.conv3a, self.conv3b = conv3(c2, c3), conv3(c3, c3)
        self.conv4a, self.conv4b = conv3(c3, c4), conv3(c4, c4)
        self.convPa = conv3(c4, c5)
        self.convPb = nn.Conv2d(c5, CELL * CELL + 1, kernel_size=1, stride=1, padding=0)
        self.convDa = conv3(c4, c5)
        self.convDb = nn.Conv2d(c5, d1, kernel_size=1, stride=1, padding=0)

    def forward(self, x: torch.Tensor):
        relu, pool = F.relu, lambda t: F.max_pool2d(t, kernel_size=2, stride=2)
        x = pool(relu(self.conv1b(relu(self.conv1a(x)))))
        x = pool(relu(self.conv2b(relu(self.conv2a(x)))))
        x = pool(relu(self.conv3b(relu(self.conv3a(x)))))
        x = relu(self.conv4b(relu(self.conv4a(x))))
        semi = self.convPb(relu(self.convPa(x)))
        desc = F.normalize(self.convDb(relu(self.convDa(x))), p=2, dim=1)
        return semi, desc


# ---------------------------------------------------------------- pure post-processing functions
def dense_scores(semi: torch.Tensor) -> torch.Tensor:
    """Detector logits [B, 65, Hc, Wc] -> keypoint probabilities [B, 8 Hc, 8 Wc] (dustbin dropped)."""
    B, _, Hc, Wc = semi.shape
    prob = semi.softmax(1)[:, :-1]
    return prob.reshape(B, CELL, CELL, Hc, Wc).permute(0, 3, 1, 4, 2).reshape(B, Hc * CELL, Wc * CELL)


def select_keypoints(scores: torch.Tensor, threshold: float, border: int, max_keypoints: int):
    """scores [H, W] (after NMS) -> (keypoints [K, 2] float (x, y), scores [K]), strongest first: above
    `threshold`, at least `border` pixels from each edge, at most `max_keypoints` (<= 0: all)."""
    H, W = scores.shape
    valid = scores > threshold
    if border > 0:
        inner = torch.zeros_like(valid)
        inner[border:H - border, border:W - border] = True
        valid &= inner
    ys, xs = torch.nonzero(valid, as_tuple=True)
    s = scores[ys, xs]
    if 0 < max_keypoints < len(s):
        s, idx = torch.topk(s, max_keypoints)
    else:
        s, idx = torch.sort(s, descending=True)
    kpts = torch.stack([xs[idx], ys[idx]], -1).to(scores.dtype)
    return kpts, s


def sample_descriptors(keypoints: torch.Tensor, desc: torch.Tensor, cell: int = CELL) -> torch.Tensor:
    """Bilinear interpolation of the coarse map at pixel keypoints, then L2 normalisation (SuperGlue's
    convention: pixel centres of the 1/8 map). keypoints [K, 2] (x, y) pixels, desc [1, D, Hc, Wc] -> [K, D]."""
    _, D, Hc, Wc = desc.shape
    if len(keypoints) == 0:
        return desc.new_zeros(0, D)
    kp = keypoints - cell / 2 + 0.5
    kp = kp / kp.new_tensor([Wc * cell - cell / 2 - 0.5, Hc * cell - cell / 2 - 0.5])
    grid = (kp * 2 - 1).view(1, 1, -1, 2)
    out = F.grid_sample(desc, grid, mode="bilinear", align_corners=True)  # [1, D, 1, K]
    return F.normalize(out[0, :, 0].t(), p=2, dim=1)


# ---------------------------------------------------------------- weights
def load_superpoint_state(path) -> dict:
    """The MagicLeap state dict at `path`, checked against the architecture. FileNotFoundError when missing,
    ValueError for anything that is not a fitting SuperPoint state dict."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SuperPoint weights not found: {path}")
    try:
        state = torch_load_tensors(path)
    except Exception as e:  # unpickling, zip and weights_only refusals all land here
        raise ValueError(f"{path} is not a readable PyTorch state dict ({e.__class__.__name__}); "
                         "expected MagicLeap's superpoint_v1.pth") from e
    if isinstance(state, dict):
        for key in ("state_dict", "model"):  # common checkpoint wrappers
            if isinstance(state.get(key), dict):
                state = state[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path} holds no state dict of tensors: expected MagicLeap's superpoint_v1.pth")
    state = {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}
    expected = SuperPointNet().state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing[:4])}" + (" ..." if len(missing) > 4 else ""))
        if unexpected:
            parts.append(f"unexpected {', '.join(unexpected[:4])}" + (" ..." if len(unexpected) > 4 else ""))
        raise ValueError(f"{path} is not a SuperPoint (MagicLeap layout) state dict: {'; '.join(parts)}")
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise ValueError(f"{path}: '{k}' has shape {tuple(state[k].shape)}, SuperPoint expects {tuple(v.shape)}")
        if not torch.isfinite(state[k]).all():
            raise ValueError(f"{path}: '{k}' holds NaN or infinite values")
    return state


class SuperPointExtractor(NetworkExtractor):
    """SuperPoint keypoints and 256-d descriptors for the `Extractor` interface.

    Keypoints are (x, y) in pixels of the given image (integer pixel positions of the score map),
    scores are the detector probabilities, strongest first.
    """

    name = "superpoint"
    descriptor_dim = DESCRIPTOR_DIM
    min_side = CELL

    def __init__(self, weights_path, max_keypoints: int = 1024, nms_radius: int = 4, keypoint_threshold: float = 0.005,
                 remove_borders: int = 4, device: str = "cpu"):
        self.max_keypoints = int(max_keypoints)
        self.nms_radius, self.keypoint_threshold, self.remove_borders = int(nms_radius), float(keypoint_threshold), int(remove_borders)
        self.device = torch.device(device)
        self.net = SuperPointNet()
        self.net.load_state_dict(load_superpoint_state(weights_path))
        self.net = self.net.to(self.device).eval()
        self._cache = (None, None)  # (image digest, network output) of the last image

    @torch.inference_mode()
    def _forward(self, gray: np.ndarray):
        key = image_key(gray)
        if self._cache[0] != key:
            x = torch.from_numpy(gray).to(self.device, torch.float32)[None, None] / 255.0
            self._cache = (key, self.net(x))
        return self._cache[1]

    def _detect(self, gray) -> Features:
        h, w = gray.shape
        semi, desc = self._forward(gray)
        scores = simple_nms(dense_scores(semi), self.nms_radius)[0]
        kpts, s = select_keypoints(scores, self.keypoint_threshold, self.remove_borders, self.max_keypoints)
        return Features.from_tensors(kpts, s, sample_descriptors(kpts, desc), (w, h))

    def _describe(self, gray, keypoints):
        return sample_descriptors(keypoints, self._forward(gray)[1])
