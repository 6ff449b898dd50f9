"""Give SAM weights whose transformer is LightGlue-ALIKED's (a LightGlue start and what was fine-tuned from it)
LightGlue's token-confidence and matchability heads, and turn on adaptive depth and width (sam.model.adaptive;
README "Adaptive inference"):

    python tools/adaptive_heads.py --weights runs/x/checkpoint_best.safetensors --out weights/sam_aliked.safetensors

The other tensors and the metadata are kept; -1 turns a mechanism off (the heads stay in the file). Defaults: point
pruning at LightGlue's 0.99, early stopping off: SAM's head is trained on the last layer's tokens only, and on
earlier ones it loses most matches (README "Adaptive inference").
"""
from __future__ import annotations

import argparse

from sam.io.weights import read_weights, save_weights
from sam.model import SAM, load_sam
from sam.model.lightglue_start import adaptive_heads_state
from sam.model.pretrained import decode_meta
from sam.peers import load_lightglue


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--depth-confidence", type=float, default=-1.0, help="-1 off (default); LightGlue's 0.95")
    ap.add_argument("--width-confidence", type=float, default=0.99, help="LightGlue's default 0.99; -1 off")
    a = ap.parse_args()
    base, _ = load_sam(a.weights)
    if base.conf["layer_type"] != "sequential":
        raise SystemExit(f"error: {a.weights} is not a LightGlue start (layer_type {base.conf['layer_type']}): "
                         "LightGlue's heads fit only LightGlue's transformer")
    conf = {**base.conf, "adaptive_heads": True, "depth_confidence": a.depth_confidence,
            "width_confidence": a.width_confidence}
    model = SAM(conf)
    state = {**base.state_dict(), **adaptive_heads_state(load_lightglue("lightglue", adaptive=False).state_dict(),
                                                          conf["n_layers"])}
    model.load_state_dict(state)
    meta = {k: v for k, v in decode_meta(read_weights(a.weights)[1]).items() if k not in ("format", "config")}
    save_weights(model, a.out, meta)
    print(f"{a.out}: {a.weights} + LightGlue-ALIKED's adaptive heads, depth {a.depth_confidence}, width {a.width_confidence}")


if __name__ == "__main__":
    main()
