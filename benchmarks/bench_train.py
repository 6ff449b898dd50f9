"""Training throughput (pairs/s) at 512 keypoints for the paper config and the CPU recipes, per code path:

- reference: log-space Sinkhorn (`model.train_sinkhorn_mode=log`) and shared-S cross-attention
  (`model.train_cross_attention=shared`), fp32 -- the code of earlier releases;
- fast (shared S): exp-domain Sinkhorn with the reference's cross-attention (the fast path before flash
  cross-attention in training), fp32;
- fast: exp-domain Sinkhorn and flash cross-attention (the defaults; the reference's gradients,
  tests/test_fast_paths.py), fp32;
- fast + bf16: the same under bf16 autocast of the network (`train.bf16`; attention stays torch's fp32 kernel on a
  CPU, `sam.model.attention.sdpa`), where the CPU has AMX/AVX512-BF16.

    python benchmarks/bench_train.py [--steps 4] [--batch-size 8] [--keypoints 512] [--threads N] [--profile N]

--profile N: also print the N operators with the most self CPU time in two fast fp32 steps of the ALIKED CPU recipe.

Random keypoints and descriptors with ground truth from a known permutation, at the recipe's own score scale
(nn_init's alpha puts most exp() arguments into underflow, as a trained model does); one optimizer step =
forward + loss + backward + AdamW, as in `samcli train`. Median step of `--steps` after one warm-up step, the paths'
steps interleaved.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from sam import SAM
from sam.config import load_config
from sam.precision import cpu_has_fast_bf16

ROOT = Path(__file__).resolve().parents[1]


def batch(B, K, dim, seed=0, padding=0.0):
    """Random pairs with GT from a known permutation; padding > 0: each image's last up to `padding` * K keypoints
    are padding (mask False, GT ignored), as `data.mask_padding` gives real training pairs."""
    g = torch.Generator().manual_seed(seed)
    size = torch.tensor([[640.0, 480.0]] * B)
    img = lambda: {"keypoints": torch.rand(B, K, 2, generator=g) * 400, "descriptors": torch.randn(B, K, dim, generator=g),
                   "scores": torch.rand(B, K, generator=g), "image_size": size}
    gt0 = torch.stack([torch.randperm(K, generator=g) for _ in range(B)])
    gt0[:, K // 2:] = -1
    gt1 = torch.full((B, K), -1, dtype=torch.long)
    for b in range(B):
        pos = gt0[b] >= 0
        gt1[b, gt0[b, pos]] = torch.nonzero(pos).squeeze(1)
    data, gt = {"image0": img(), "image1": img()}, {"gt_matches0": gt0, "gt_matches1": gt1}
    if padding > 0:
        for i, name in enumerate(("image0", "image1")):
            valid = K - torch.randint(0, int(padding * K) + 1, (B,), generator=g)
            mask = torch.arange(K)[None] < valid[:, None]
            data[name]["mask"] = mask
            gt[f"gt_matches{i}"] = gt[f"gt_matches{i}"].masked_fill(~mask, -2)
    return data, gt


# path -> (train_sinkhorn_mode, train_cross_attention, bf16 autocast)
PATHS = {"reference": ("log", "shared", False), "fast (shared S)": ("exp", "shared", False), "fast": ("exp", "flash", False),
         "fast + bf16": ("exp", "flash", True)}


def training_step(conf: dict, B: int, K: int, path: str = "fast", padding: float = 0.0):
    """-> step(): one optimizer step of a fresh model of `conf` on one random batch, along `path`."""
    sinkhorn, cross, bf16 = PATHS[path]
    model = SAM({**conf, "train_sinkhorn_mode": sinkhorn, "train_cross_attention": cross}).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    data, gt = batch(B, K, conf["input_dim"], padding=padding)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = model.loss(model(data), gt)["total"].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return step


def pairs_per_second(conf: dict, steps: int, B: int, K: int, paths: list[str], padding: float = 0.0) -> list[float]:
    """Pairs/s of each path: the median step of `steps`, the paths' steps interleaved so that a shared machine's
    drifting load hits all of them alike."""
    step_fns = [training_step(conf, B, K, path, padding) for path in paths]
    times = [[] for _ in paths]
    for i in range(steps + 1):  # the first step warms up allocators
        for fn, ts in zip(step_fns, times):
            t = time.perf_counter()
            fn()
            if i:
                ts.append(time.perf_counter() - t)
    return [B / sorted(ts)[len(ts) // 2] for ts in times]


def print_profile(conf: dict, B: int, K: int, rows: int, padding: float = 0.0):
    from torch.profiler import ProfilerActivity, profile

    step = training_step(conf, B, K, "fast", padding)
    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
        step()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows, max_name_column_width=60))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--keypoints", type=int, default=512)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--profile", type=int, default=0, metavar="N")
    ap.add_argument("--padding", type=float, default=0.0, help="up to this fraction of each image's keypoints padded")
    ap.add_argument("--paths", default=None, help=f"comma-separated subset of: {', '.join(PATHS)} (first: the baseline)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    recipes = {"paper (configs/homography.yaml)": load_config(ROOT / "configs/homography.yaml")["model"],
               "CPU recipe (configs/cpu.yaml)": load_config(ROOT / "configs/cpu.yaml")["model"],
               "CPU recipe, ALIKED (configs/cpu_aliked.yaml)": load_config(ROOT / "configs/cpu_aliked.yaml")["model"]}
    paths = [p for p in PATHS if "bf16" not in p or cpu_has_fast_bf16()]
    if a.paths:
        paths = [p.strip() for p in a.paths.split(",")]
        unknown = [p for p in paths if p not in PATHS]
        if unknown or len(paths) < 2:
            ap.error(f"--paths: two or more of {', '.join(PATHS)}")
    print(f"pairs/s, batch {a.batch_size}, {a.keypoints} keypoints (up to {a.padding:.0%} padded), {torch.get_num_threads()} threads, "
          f"bf16 {'available' if cpu_has_fast_bf16() else 'not available'} on this CPU")
    print("| recipe | params | " + " | ".join(paths) + f" | {paths[-1]} / {paths[0]} |")
    print("|---|---|" + "---|" * len(paths) + "---|")
    for name, conf in recipes.items():
        n = sum(p.numel() for p in SAM(conf).parameters())
        speeds = pairs_per_second(conf, a.steps, a.batch_size, a.keypoints, paths, a.padding)
        print(f"| {name} | {n / 1e6:.2f}M | " + " | ".join(f"{v:.2f}" for v in speeds)
              + f" | x{speeds[-1] / speeds[0]:.2f} |", flush=True)
    if a.profile:
        print_profile(recipes["CPU recipe, ALIKED (configs/cpu_aliked.yaml)"], a.batch_size, a.keypoints, a.profile, a.padding)


if __name__ == "__main__":
    main()
