"""Grow a trained SAM. Deepen it without changing what it does: append layers whose residual branches start at
zero (the `nn_init` start of a layer, an identity map), so the grown model gives the trained model's assignment
exactly and training can put the new layers' capacity to use from there. With --rotary, add the rotary encoding
of relative positions (`model.rotary`, W_r drawn as in a new model: the start is no longer exact). With --qk-gain G,
replace every layer's Q and K by G x one orthogonal matrix (`model.qk_init_gain`): a trained model whose attention is
uniform (README "Attention that attends") gets attention that retrieves by descriptor similarity, to fine-tune from.

    python tools/grow_layers.py weights/sam_aliked.safetensors --n-layers 8 --out runs/grow/init.safetensors
    samcli train --config configs/cpu_aliked_parallax.yaml --set model.n_layers=8 \
        --set train.init_weights=runs/grow/init.safetensors ...
    python tools/grow_layers.py weights/sam_aliked.safetensors --rotary --out runs/rotary/init.safetensors
    python tools/grow_layers.py weights/sam_aliked.safetensors --rotary --qk-gain 8 --out runs/sharp/init.safetensors
"""
from __future__ import annotations

import argparse

import torch

from sam.io.weights import save_weights
from sam.model import SAM, load_sam


def grow(model: SAM, n_layers: int, rotary: bool = False, qk_gain: float = 0.0) -> SAM:
    """A model of `n_layers` >= model's whose first layers and every other tensor are `model`'s; the appended
    layers are nn_init layers (zero last linear of each message MLP: x -> x for image and group tokens).
    rotary: the model with the rotary encoding added (a new W_r; a model that has one keeps it).
    qk_gain > 0: every layer's Q and K replaced by qk_gain x one orthogonal matrix per layer (biases 0)."""
    old = model.conf["n_layers"]
    if n_layers < old:
        raise ValueError(f"--n-layers {n_layers} is fewer than the model's {old}")
    torch.manual_seed(0)
    rotary = rotary or model.conf["rotary"]
    grown = SAM({**model.conf, "n_layers": n_layers, "nn_init": True, "rotary": rotary}).eval()
    state = grown.state_dict()
    for k, v in model.state_dict().items():
        state[k] = v
    grown.load_state_dict(state)
    grown.conf["nn_init"] = model.conf["nn_init"]
    if qk_gain:
        grown._init_attention_as_retrieval(qk_gain)
        grown.conf["qk_init_gain"] = qk_gain
    return grown


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--n-layers", type=int, help="layers of the grown model (default: the model's)")
    ap.add_argument("--rotary", action="store_true", help="add the rotary encoding of relative positions")
    ap.add_argument("--qk-gain", type=float, default=0.0,
                    help="replace each layer's Q and K by this gain x one orthogonal matrix (default 0: keep them)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    model, meta = load_sam(a.weights, "cpu", inference_dtype="float32")
    n_layers = a.n_layers or model.conf["n_layers"]
    grown = grow(model, n_layers, a.rotary, a.qk_gain)
    extra = {k: v for k, v in meta.items() if k not in ("format", "config")}
    extra["grown_from"] = {"weights": a.weights, "n_layers": model.conf["n_layers"], "rotary": model.conf["rotary"],
                          "qk_gain": a.qk_gain}
    save_weights(grown, a.out, extra)
    print(f"{a.out}: {model.conf['n_layers']} -> {n_layers} layers, rotary {model.conf['rotary']} -> {grown.conf['rotary']}, "
          f"qk gain {a.qk_gain or 'kept'}")


if __name__ == "__main__":
    main()
