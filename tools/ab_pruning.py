"""Time the shipped SAM with and without point pruning on graf1/graf3, interleaved in one process (README
"Adaptive inference"): timings of this shared machine drift between runs, so the two are compared call by call.

    python tools/ab_pruning.py [--weights weights/sam_aliked.safetensors] [--repeats 8] [--threads 2]
"""
import argparse
import statistics

import torch

from sam.eval.bench import graf_pair
from sam.eval.timing import time_calls
from sam.model.pretrained import load_sam


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="weights/sam_aliked.safetensors")
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--width-confidence", type=float, default=0.99, help="the pruned model's")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    models = {w: load_sam(args.weights, width_confidence=w)[0].eval() for w in (args.width_confidence, -1.0)}
    for n in (512, 1024, 2048):
        data = graf_pair(n)
        times = {w: [] for w in models}
        with torch.inference_mode():
            for m in models.values():  # warm-up
                m(data)
            for _ in range(args.repeats):  # one call of each in turn, so that drift hits both alike
                for w, m in models.items():
                    times[w].append(1000 * time_calls(lambda: m(data), repeats=1, warmup=0)[0])
        pruned, full = (statistics.median(times[w]) for w in models)
        print(f"{n} keypoints: pruned {pruned:.0f} ms, full {full:.0f} ms, ratio {pruned / full:.2f}", flush=True)


if __name__ == "__main__":
    main()
