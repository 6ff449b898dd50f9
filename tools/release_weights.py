"""Release a trained model: a run's model or checkpoint_*.safetensors (or the uniform average of several weights
of one architecture, e.g. two stages of one training or the last checkpoints of one run: --average-with) to
the shipped path, with the θ chosen on the validation split and a description of how it was made in the
metadata. A checkpoint's features are read from the run's training data (config data.train).

    python tools/release_weights.py runs/cpu_ft/model.safetensors [--average-with runs/stage1/model.safetensors] \
        --out weights/sam_sift.safetensors --match-threshold 0.2 --threshold-from "val sweep (tools/eval_shipped.sh)" \
        --recipe "configs/cpu.yaml + ..." --data "..."

--width-confidence W (a LightGlue start only) adds LightGlue-ALIKED's token-confidence and matchability heads and
prunes points at inference (sam.model.adaptive, README "Adaptive inference"); --depth-confidence turns on early
stopping too (off by default: SAM's head is trained on the last layer's tokens only).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from sam.io.weights import save_weights
from sam.model import load_sam
from sam.model.lightglue_start import with_adaptive_heads
from sam.train.checkpoint import is_checkpoint, load_checkpoint


def load_any(path, match_threshold=None):
    """(SAM in eval mode, decoded metadata) from a released safetensors or a training checkpoint."""
    if not is_checkpoint(path):
        return load_sam(path, match_threshold=match_threshold)
    from sam.data.pairs import PairDataset
    from sam.model import SAM

    ckpt = load_checkpoint(path)
    conf = {**ckpt["config"]["model"], **({"match_threshold": match_threshold} if match_threshold is not None else {})}
    model = SAM(conf).eval()
    model.load_state_dict(ckpt["model"])
    train = ckpt["config"]["data"]["train"]
    first = train[0] if isinstance(train, list) else train  # a mix shares one kind of features (sam.data.mix)
    features = str(PairDataset(first).attrs.get("features", "rootsift"))
    return model, {"step": int(ckpt["step"]), "features": features}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--average-with", action="append", default=[], help="more weights to average with (same config)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--match-threshold", type=float, required=True)
    ap.add_argument("--threshold-from", required=True, help="how θ was chosen (never on test pairs)")
    ap.add_argument("--recipe", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--width-confidence", type=float, default=None,
                    help="add LightGlue's adaptive heads and prune points at inference (LightGlue: 0.99)")
    ap.add_argument("--depth-confidence", type=float, default=-1.0, help="with --width-confidence: early stopping (-1 off)")
    ap.add_argument("--bidirectional", action="store_true", help="score both image orders at inference (model.bidirectional)")
    a = ap.parse_args()
    model, meta = load_any(a.weights, a.match_threshold)
    if a.average_with:
        states = [model.state_dict()] + [load_any(w)[0].state_dict() for w in a.average_with]
        # integer buffers (BatchNorm's num_batches_tracked) are kept from the first file; weights without
        # model.scale_ori are those with its input weights at zero (sam.model.encoding), so they average as zeros
        model.load_state_dict({k: sum(s[k] if k in s or ".scale_ori." not in k else torch.zeros_like(v) for s in states)
                               / len(states) if v.is_floating_point() else v for k, v in states[0].items()})
    if a.bidirectional:
        model.conf["bidirectional"] = True
    if a.width_confidence is not None:
        try:
            model = with_adaptive_heads(model, a.depth_confidence, a.width_confidence)
        except ValueError as e:
            raise SystemExit(f"error: {a.weights}: {e}") from None
    extra = {k: v for k, v in meta.items() if k not in ("format", "config")}
    extra.update(recipe=a.recipe, data=a.data, match_threshold_from=a.threshold_from)
    if a.average_with:
        extra["averaged_with"] = a.average_with
    save_weights(model, a.out, extra)
    print(f"{a.out}: step {extra.get('step')}, θ = {a.match_threshold}")


if __name__ == "__main__":
    main()
