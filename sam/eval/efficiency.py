"""Efficiency (paper Table 6): parameter count and median forward time of the matcher at a few keypoint
counts, on random inputs (one image pair, 640x480, both images with the same number of keypoints),
under torch.inference_mode, with the bench's timer (sam.eval.timing). Feature extraction is not timed."""
from __future__ import annotations

import platform

import numpy as np
import torch

from .timing import time_calls

KEYPOINTS = (512, 1024, 2048)


def count_parameters(model: torch.nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def random_inputs(num_keypoints: int, input_dim: int, batch: int = 1, size=(640, 480), seed: int = 0, device="cpu") -> dict:
    """Model input with uniform keypoints in a `size` image, unit random descriptors, uniform scores."""
    g = torch.Generator().manual_seed(seed)

    def image():
        kpts = torch.rand(batch, num_keypoints, 2, generator=g) * torch.tensor([float(size[0]), float(size[1])])
        desc = torch.nn.functional.normalize(torch.randn(batch, num_keypoints, input_dim, generator=g), dim=-1)
        return {"keypoints": kpts.to(device), "descriptors": desc.to(device),
                "scores": torch.rand(batch, num_keypoints, generator=g).to(device),
                "image_size": torch.tensor([[float(size[0]), float(size[1])]] * batch, device=device)}

    return {"image0": image(), "image1": image()}


def measure_efficiency(model, keypoints=KEYPOINTS, repeats: int = 10, warmup: int = 2, device="cpu",
                       progress=None) -> dict:
    """Table 6 for one model: {"params", "params_m", "rows": [{"keypoints", "median_ms", ...}], ...}.
    `progress(n)` after each keypoint count."""
    if repeats < 1:
        raise ValueError("repeats must be at least 1")
    model = model.to(device).eval()
    rows = []
    for n in keypoints:
        if n < 1:
            raise ValueError(f"keypoint counts must be positive, not {n}")
        data = random_inputs(int(n), model.conf["input_dim"], device=device)
        with torch.inference_mode():
            t = np.array(time_calls(lambda: model(data), repeats, warmup, device)[1]) * 1000
        rows.append({"keypoints": int(n), "median_ms": float(np.median(t)), "min_ms": float(t.min()),
                     "max_ms": float(t.max()), "repeats": repeats})
        if progress:
            progress(n)
    params = count_parameters(model)
    return {"kind": "efficiency", "params": params, "params_m": params / 1e6, "rows": rows,
            "config": dict(model.conf), "device": str(device), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "cpu": platform.processor() or platform.machine(), "warmup": warmup}
