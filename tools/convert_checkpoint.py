"""Rewrite a pickled training checkpoint (`checkpoint_*.pt` of versions before safetensors checkpoints) as
`checkpoint_*.safetensors` next to it, the only format `samcli train --resume` and `train.init_weights` read.
The .pt is read once here with torch.load(weights_only=True), which runs no pickled code.

    python tools/convert_checkpoint.py runs/NAME/checkpoint_last.pt [--remove]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from sam.io.weights import torch_load_tensors
from sam.train.checkpoint import load_checkpoint, write_checkpoint


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--remove", action="store_true", help="delete each .pt once its conversion reads back equal")
    args = ap.parse_args()
    for path in args.checkpoints:
        state = torch_load_tensors(path)
        out = path.with_suffix(".safetensors")
        write_checkpoint(out, state)
        back = load_checkpoint(out)
        assert back["step"] == state["step"] and all((back["model"][k] == v).all() for k, v in state["model"].items())
        if args.remove:
            path.unlink()
        print(f"{path} -> {out} (step {back['step']})")


if __name__ == "__main__":
    main()
