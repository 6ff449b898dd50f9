"""Make a trained SAM's two per-image message MLPs one (model.separate_mlps=False), the start of a model that
treats both images alike by construction: exchanging the images transposes its scores, so it needs no
bidirectional scoring (half its network time) to give the same matches in either order.

    python tools/share_mlps.py weights/sam_aliked.safetensors --merge mean --out runs/shared/init.safetensors
    samcli train --config configs/cpu_aliked_parallax.yaml --set model.separate_mlps=false \
        --set train.init_weights=runs/shared/init.safetensors ...

--merge mean averages the two MLPs' tensors; mlp0 / mlp1 keep one of them.
"""
from __future__ import annotations

import argparse

import torch

from sam.io.weights import save_weights
from sam.model import SAM, load_sam

MERGES = ("mean", "mlp0", "mlp1")


def share_mlps(model: SAM, merge: str = "mean") -> SAM:
    """A separate_mlps=False copy of `model` whose shared MLP is `merge` of its mlp0 and mlp1; every other
    tensor is `model`'s. A model that already shares its MLPs comes back unchanged (as a copy)."""
    if merge not in MERGES:
        raise ValueError(f"--merge must be one of {MERGES}, not {merge!r}")
    shared = SAM({**model.conf, "separate_mlps": False}).eval()
    state = model.state_dict()
    out = {}
    for key in shared.state_dict():
        if ".mlp0." in key and key.replace(".mlp0.", ".mlp1.") in state:
            a, b = state[key], state[key.replace(".mlp0.", ".mlp1.")]
            out[key] = {"mean": 0.5 * (a + b), "mlp0": a, "mlp1": b}[merge].clone()
        else:
            out[key] = state[key].clone()
    shared.load_state_dict(out)
    return shared


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--merge", default="mean", choices=MERGES)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    model, meta = load_sam(a.weights, "cpu", inference_dtype="float32")
    shared = share_mlps(model, a.merge)
    shared.conf["bidirectional"] = False  # symmetric already: scoring both orders would give the same scores
    extra = {k: v for k, v in meta.items() if k not in ("format", "config")}
    extra["shared_from"] = {"weights": a.weights, "merge": a.merge}
    save_weights(shared, a.out, extra)
    print(f"{a.out}: MLPs shared ({a.merge})")


if __name__ == "__main__":
    main()
