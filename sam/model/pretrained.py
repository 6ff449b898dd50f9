"""A SAM from released weights (sam.io.weights format): the model in eval mode and its metadata."""
from __future__ import annotations

import json

from ..io.weights import read_weights, state_mismatch, weights_path
from .matcher import SAM


def decode_meta(meta: dict) -> dict:
    """Metadata values are JSON strings in the file: decoded here (undecodable ones kept as text)."""
    out = {}
    for k, v in meta.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def load_sam(path=None, device="cpu", **overrides) -> tuple[SAM, dict]:
    """(SAM in eval mode, decoded metadata: "features", "step", "recipe", ...) from a safetensors file or a shipped
    model's name (default: sam.io.weights.DEFAULT_WEIGHTS, the shipped SAM-ALIKED). `overrides` change inference-only keys such as match_threshold or
    sinkhorn_iterations. ValueError in one line for a file that holds no usable SAM."""
    path = weights_path(path)
    state, meta = read_weights(path)
    try:
        conf = json.loads(meta["config"])
    except ValueError as e:
        raise ValueError(f"{path}: the model config in its metadata is not valid JSON") from e
    if not isinstance(conf, dict):
        raise ValueError(f"{path}: the model config in its metadata is not a JSON object")
    conf.pop("inference_dtype", None)  # a property of the machine, not of the weights: the default (auto) applies
    conf.update({k: v for k, v in overrides.items() if v is not None})
    try:
        model = SAM(conf)
    except Exception as e:  # unknown keys, impossible sizes (num_heads 0...): another model's file
        raise ValueError(f"{path} holds no usable SAM config: {str(e).splitlines()[0]}") from e
    mismatch = state_mismatch(state, model)
    if mismatch:
        raise ValueError(f"weights in {path} do not fit their config: {mismatch}")
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(f"weights in {path} do not fit their config: {str(e).splitlines()[0]}") from e
    meta = decode_meta(meta)
    meta.setdefault("features", "rootsift")  # weights from before features were recorded
    return model.to(device).eval(), meta
