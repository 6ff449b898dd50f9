"""Release a trained model: copy a run's safetensors to the shipped path with the θ chosen on the
validation split and a description of how it was made in the metadata.

    python tools/release_weights.py runs/cpu_ft/model.safetensors --out weights/sam_sift.safetensors \
        --match-threshold 0.2 --threshold-from "val sweep (tools/eval_shipped.sh)" \
        --recipe "configs/cpu.yaml + ..." --data "..."
"""
from __future__ import annotations

import argparse
import json

from sam.io.weights import load_model, read_weights, save_weights


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--out", required=True)
    ap.add_argument("--match-threshold", type=float, required=True)
    ap.add_argument("--threshold-from", required=True, help="how θ was chosen (never on test pairs)")
    ap.add_argument("--recipe", required=True)
    ap.add_argument("--data", required=True)
    a = ap.parse_args()
    _, meta = read_weights(a.weights)
    model = load_model(a.weights, match_threshold=a.match_threshold)
    extra = {k: json.loads(v) for k, v in meta.items() if k not in ("format", "config")}
    extra.update(recipe=a.recipe, data=a.data, match_threshold_from=a.threshold_from)
    save_weights(model, a.out, extra)
    print(f"{a.out}: step {extra.get('step')}, θ = {a.match_threshold}")


if __name__ == "__main__":
    main()
