"""Write a SAM whose transformer is pretrained LightGlue-ALIKED's (sam.model.lightglue_start), to fine-tune from
(`train.init_weights`) or to score as it is:

    python tools/lightglue_start.py --dustbin 4 --match-threshold 0.2 --out runs/lgstart/init.safetensors
    python tools/lightglue_start.py --features rootsift --dustbin 12 --out runs/sift_arms/lgstart_init.safetensors   # tools/arms_sift.sh

`--features` names the descriptors the weights are for: another 128-d descriptor than the peer's own (RootSIFT for
LightGlue-ALIKED) starts from the peer's input projection and needs fine-tuning to fit it.
"""
from __future__ import annotations

import argparse

from sam.io.weights import save_weights
from sam.model.lightglue_start import sam_from_lightglue
from sam.peers import load_lightglue


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dustbin", type=float, required=True, help="the dustbin score (LightGlue's similarities: ~0-40)")
    ap.add_argument("--match-threshold", type=float, default=0.2)
    ap.add_argument("--features", default="aliked", help="the features the weights are for (default aliked)")
    ap.add_argument("--adaptive-heads", action="store_true", help="copy the peer's confidence and matchability heads "
                    "too (sam.model.adaptive; off by default: depth/width stay -1)")
    ap.add_argument("--seed", type=int, default=0, help="draw of SAM's own parts (group tokens, grouping)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    model = sam_from_lightglue(load_lightglue("lightglue", adaptive=False), a.dustbin, a.seed,
                               match_threshold=a.match_threshold, adaptive_heads=a.adaptive_heads)
    save_weights(model, a.out, {"features": a.features, "lightglue_start": {"peer": "lightglue", "dustbin": a.dustbin,
                                                                            "seed": a.seed}})
    print(f"{a.out}: LightGlue-ALIKED's transformer for {a.features} features, dustbin {a.dustbin}, theta {a.match_threshold}")


if __name__ == "__main__":
    main()
