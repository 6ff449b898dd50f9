"""Write a SAM whose transformer is pretrained LightGlue-ALIKED's (sam.model.lightglue_start), to fine-tune from
(`train.init_weights`) or to score as it is:

    python tools/lightglue_start.py --dustbin 4 --match-threshold 0.2 --out runs/lgstart/init.safetensors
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
    ap.add_argument("--seed", type=int, default=0, help="draw of SAM's own parts (group tokens, grouping)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    model = sam_from_lightglue(load_lightglue("lightglue", adaptive=False), a.dustbin, a.seed,
                               match_threshold=a.match_threshold)
    save_weights(model, a.out, {"features": "aliked", "lightglue_start": {"peer": "lightglue", "dustbin": a.dustbin,
                                                                          "seed": a.seed}})
    print(f"{a.out}: LightGlue-ALIKED's transformer, dustbin {a.dustbin}, theta {a.match_threshold}")


if __name__ == "__main__":
    main()
