"""Early stopping of SAM-ALIKED on graf1 -> graf3 (README "Adaptive inference"): per weights and depth_confidence,
the layers run, the matches, the correct ones (< 3 px under H1to3p) and the median time of the matcher, on the same
ALIKED keypoints. Weights trained with model.deep_supervision and adaptive_heads carry their own heads; released
weights carry LightGlue's.

    python tools/probe_early_stopping.py WEIGHTS [WEIGHTS ...] [--depth -1,0.95,0.9] [--keypoints 1024] [--threads 2]
"""
import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from release_weights import load_any  # noqa: E402  (released weights or a training checkpoint)

from sam.eval.bench import ASSETS, graf_pair  # noqa: E402
from sam.eval.hpatches import read_homography  # noqa: E402
from sam.eval.metrics import homography_match_correctness  # noqa: E402
from sam.eval.timing import time_calls  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", nargs="+")
    ap.add_argument("--depth", default="-1,0.95,0.9", help="depth_confidence values (-1: all layers)")
    ap.add_argument("--width", type=float, default=-1.0, help="width_confidence (point pruning; -1 off)")
    ap.add_argument("--keypoints", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    missing = [w for w in args.weights if not Path(w).is_file()]
    if missing:
        raise SystemExit(f"error: no such weights file: {missing[0]}")
    torch.set_num_threads(args.threads)
    data = graf_pair(args.keypoints)
    H = read_homography(ASSETS / "H1to3p.xml")
    k0, k1 = (data[f"image{i}"]["keypoints"][0].numpy() for i in (0, 1))
    print("| weights | depth_confidence | layers run | matches | correct | median ms |")
    print("|---|---|---|---|---|---|")
    for path in args.weights:
        model = load_any(path)[0].eval()
        if not model.conf["adaptive_heads"]:
            raise SystemExit(f"error: {path} has no adaptive heads (model.adaptive_heads)")
        for depth in (float(d) for d in args.depth.split(",")):
            model.conf = {**model.conf, "depth_confidence": depth, "width_confidence": args.width}
            with torch.inference_mode():
                out = model(data)
                ms = time_calls(lambda: model(data), repeats=args.repeats, warmup=1)[0] * 1000
            m = out["matches0"][0].numpy()
            correct = int(homography_match_correctness(k0, k1, m, H).sum())
            print(f"| {path} | {depth:g} | {out['stop']} | {int((m >= 0).sum())} | {correct} | {ms:.0f} |", flush=True)


if __name__ == "__main__":
    main()
