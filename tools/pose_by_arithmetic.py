"""Pose AUC of the shipped SAM-ALIKED on the three rendered scenes of tests/test_pose.py (seeds 5, 11, 23; 9 views,
480x360, 512 ALIKED keypoints) along three numerically equivalent inference paths: fp32, bf16 autocast with flash
cross-attention (the current rule) and bf16 with the shared exp(S) (the rule before 2026-12-18). Prints, per scene,
(mean AUC@5/10/20, precision). README "Performance": how far rounding alone moves this pose benchmark. (Where the
CPU has no fast bf16, "auto" runs fp32 and the three rows agree.)

    python tools/pose_by_arithmetic.py
"""
import json
import tempfile
from pathlib import Path

import numpy as np
import torch
from typer.testing import CliRunner

import sam.model.attention as attention
import sam.model.matcher as matcher
from sam.data.synthetic_scene import make_scene
from sam.io.weights import ALIKED_WEIGHTS
from samcli.main import app

FLASH_RULE = attention.fast_cross_attention
AUTO_DTYPE = matcher.autocast_dtype


def shared_exp_rule(q0, k0, v0, q1, k1, v1, mask0=None, mask1=None):
    """fast_cross_attention before 2026-12-18: the shared exp below the L2 limit in any dtype."""
    B, H, M, D = q0.shape
    if 0 < H * M * k1.shape[2] <= attention.SHARED_EXP_MAX_ELEMENTS:
        out = attention._shared_exp_cross_attention(q0, v0, k1, v1, mask0, mask1)
        if out is not None:
            return out
    return attention.flash_cross_attention(q0, k0, v0, q1, k1, v1, mask0, mask1)


PATHS = {"fp32": (FLASH_RULE, lambda setting, device: torch.float32),
         "bf16 flash": (FLASH_RULE, AUTO_DTYPE), "bf16 shared exp": (shared_exp_rule, AUTO_DTYPE)}


def main():
    tmp = Path(tempfile.mkdtemp())
    means = {name: [] for name in PATHS}
    for seed in (5, 11, 23):
        out = tmp / f"scene{seed}"
        make_scene(out, views=9, seed=seed, size=(480, 360))
        pairs, imgs = out / "synthetic" / "pairs_gt.txt", out / "synthetic" / "dense0" / "imgs"
        row = {}
        for name, (rule, dtype) in PATHS.items():
            attention.fast_cross_attention, matcher.autocast_dtype = rule, dtype
            result = out / f"{name.replace(' ', '_')}.json"
            r = CliRunner().invoke(app, ["eval", "pose", "--pairs", str(pairs), "--image-dir", str(imgs), "--out", str(result),
                                         "--matcher", "sam", "--max-keypoints", "512", "--features", "aliked",
                                         "--weights", str(ALIKED_WEIGHTS)])
            if r.exit_code:
                raise SystemExit(r.output)
            summary = json.loads(result.read_text())["summary"]
            auc = float(np.mean(list(summary["auc"].values())))
            means[name].append(auc)
            row[name] = (round(auc, 2), round(summary["precision"], 2))
        print(f"scene {seed}: {row}", flush=True)
    attention.fast_cross_attention, matcher.autocast_dtype = FLASH_RULE, AUTO_DTYPE
    print("mean AUC:", {name: round(float(np.mean(v)), 2) for name, v in means.items()})


if __name__ == "__main__":
    main()
