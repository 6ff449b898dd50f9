"""Released weights: safetensors with the model config as JSON metadata. Nothing else is loaded:
no pickles, so a weights file can never run code."""
from __future__ import annotations

import json
from pathlib import Path

import torch

from .atomic import atomic_output

FORMAT = "sam-matcher"
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "weights" / "sam_sift.safetensors"


def save_weights(model, path, extra: dict | None = None) -> None:
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "config": json.dumps(model.conf)}
    meta.update({k: json.dumps(v) for k, v in (extra or {}).items()})
    with atomic_output(path) as tmp:
        save_file(state, str(tmp), metadata=meta)


def read_weights(path) -> tuple[dict, dict]:
    """(state_dict, metadata) of a SAM safetensors file; ValueError for anything else."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights not found: {path}")
    with open(path, "rb") as f:
        head = f.read(16)
    if head[:2] == b"\x80\x02" or head[:2] == b"PK" or head[:1] == b"\x80":
        raise ValueError(f"{path} is a pickle/torch checkpoint: only safetensors weights are loaded")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # safetensors raises its own error types for corrupt headers
        raise ValueError(f"corrupt or unreadable safetensors file: {path}") from e
    if meta.get("format") != FORMAT or "config" not in meta:
        raise ValueError(f"{path} holds no SAM model (missing '{FORMAT}' metadata)")
    return state, meta


def load_model(path=None, device="cpu", **overrides):
    """A SAM model in eval mode from a safetensors file (default: the shipped SIFT weights).
    `overrides` change inference-only keys such as match_threshold or sinkhorn_iterations."""
    from ..model import SAM

    state, meta = read_weights(path or DEFAULT_WEIGHTS)
    conf = json.loads(meta["config"])
    conf.update({k: v for k, v in overrides.items() if v is not None})
    model = SAM(conf)
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(f"weights in {path} do not fit their config: {str(e).splitlines()[0]}") from e
    model.weights_meta = meta
    return model.to(device).eval()
