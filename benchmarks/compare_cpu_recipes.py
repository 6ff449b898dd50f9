"""Which model size trains the best matcher on a CPU? Equal-time comparison of CPU recipes.

    python benchmarks/compare_cpu_recipes.py --train data/homography/train.h5 --val data/homography/val.h5 \
        [--budget-min 8] [--throughput NAME=PAIRS_PER_S ...] [--out runs/recipes]

Every candidate is `configs/cpu.yaml` with another model size (nn_init, alpha = 50 sqrt(C), 512 keypoints,
batch 8, lr 5e-4 unless the recipe says otherwise, padding hidden). Each trains for the number of steps its measured training throughput
(`bench_train.pairs_per_second`, or --throughput) fits into the same wall-clock budget on this machine,
with a full cosine schedule over those steps, and is then scored with `samcli eval homography` metrics on
the validation pairs. Training steps are fixed by the budget, so a busy machine changes the wall time but
not the result. Finished candidates are read back; an interrupted one resumes. Writes results.json and
results.md to --out.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
from bench_train import pairs_per_second  # noqa: E402 (next to this script: on sys.path when run as one)

from sam.config import load_config  # noqa: E402
from sam.eval.baselines import build_matcher  # noqa: E402
from sam.eval.homography import evaluate_homography  # noqa: E402
from sam.io.atomic import write_text_atomic  # noqa: E402
from sam.train.loop import Trainer  # noqa: E402

# name -> (model overrides of configs/cpu.yaml, train overrides, description)
RECIPES = {
    "c64_l4": ({"descriptor_dim": 64, "n_layers": 4, "alpha_init": 400.0}, {}, "C=64, 4 layers"),
    "c128_l4": ({}, {}, "C=128, 4 layers (configs/cpu.yaml)"),
    "c128_l6": ({"n_layers": 6}, {}, "C=128, 6 layers"),
    "c256_l9": ({"descriptor_dim": 256, "n_layers": 9, "alpha_init": 800.0}, {}, "C=256, 9 layers (paper size)"),
    "c256_l9_lr1e-4": ({"descriptor_dim": 256, "n_layers": 9, "alpha_init": 800.0}, {"lr": 1.0e-4},
                       "C=256, 9 layers, lr 1e-4 (the paper's)"),
}


def recipe_config(name: str, train: str, steps: int) -> dict:
    model, train_overrides, _ = RECIPES[name]
    overrides = [f"model.{k}={v}" for k, v in model.items()] + [f"train.{k}={v}" for k, v in train_overrides.items()] + [
        "data.mask_padding=true", f"train.schedule_steps={steps}", f"train.warmup_steps={max(10, steps // 10)}",
        "train.checkpoint_every=25", "train.log_every=10", "train.num_threads=2"]
    cfg = load_config(ROOT / "configs/cpu.yaml", overrides)
    cfg["data"]["train"], cfg["data"]["val"] = str(Path(train).resolve()), None
    return cfg


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--budget-min", type=float, default=8.0, help="training wall-clock budget per recipe (idle machine)")
    ap.add_argument("--throughput", action="append", default=[], help="NAME=PAIRS_PER_S instead of measuring")
    ap.add_argument("--recipes", default=",".join(RECIPES))
    ap.add_argument("--out", default="runs/recipes")
    a = ap.parse_args()
    out = Path(a.out)
    given = {k: float(v) for k, v in (t.split("=", 1) for t in a.throughput)}
    results = {}
    for name in a.recipes.split(","):
        rdir = out / name
        done = rdir / "result.json"
        if done.is_file():
            results[name] = json.loads(done.read_text())
            print(f"{name}: finished earlier", flush=True)
            continue
        cfg = recipe_config(name, a.train, 1)
        pps = given.get(name) or pairs_per_second(cfg["model"], 2, cfg["train"]["batch_size"], 512)
        steps = max(1, math.floor(pps * a.budget_min * 60 / cfg["train"]["batch_size"]))
        cfg = recipe_config(name, a.train, steps)
        print(f"{name}: {pps:.2f} pairs/s -> {steps} steps in {a.budget_min:g} min", flush=True)
        resume = (rdir / "checkpoint_last.safetensors").is_file()
        Trainer(cfg, rdir, resume=resume, quiet=True, overwrite=not resume).run()
        report = evaluate_homography(a.val, build_matcher("sam", rdir / "model.safetensors"), batch_size=8)
        s = report["summary"]
        results[name] = {"recipe": name, "description": RECIPES[name][2], "pairs_per_s": pps, "steps": steps,
                         "budget_min": a.budget_min, "params": report["matcher_info"]["params"],
                         "precision": s["precision"], "recall": s["recall"], "f1": s["f1"],
                         "auc@10px": s.get("auc@10px")}
        write_text_atomic(done, json.dumps(results[name], indent=1))
        print(f"{name}: F1 {s['f1']:.1f} AUC@10px {s.get('auc@10px', 0):.1f}", flush=True)
    lines = ["| recipe | parameters | train pairs/s | steps | val P | val R | val F1 | AUC@10px |", "|---|---|---|---|---|---|---|---|"]
    for r in results.values():
        lines.append(f"| {r['description']} | {r['params'] / 1e6:.2f}M | {r['pairs_per_s']:.2f} | {r['steps']} | "
                     f"{r['precision']:.1f} | {r['recall']:.1f} | {r['f1']:.1f} | {r['auc@10px']:.1f} |")
    write_text_atomic(out / "results.json", json.dumps(results, indent=1))
    write_text_atomic(out / "results.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
