"""How much a matcher uses context: keypoint positions, in-plane rotation, SAM's attention (README "Attention that
attends").

    python tools/probe_context.py positions data/kpval/val_k1024.h5 --weights weights/sam_aliked.safetensors
    python tools/probe_context.py positions data/kpval/val_k1024.h5 --matcher lightglue
    python tools/probe_context.py rotation data/kpval/val_k1024.h5 LG=lg.json SAM=sam.json NN=nn.json
    python tools/probe_context.py attention data/aliked/val.h5 --weights weights/sam_aliked.safetensors

`positions`: a matcher (`samcli eval homography --matcher`) on the file's pairs with the keypoint positions as stored, scrambled (each image's positions
permuted among its keypoints, descriptors kept) and all at the image centre; recall / precision of the stored
ground-truth matches (exact indices, so no position enters the scoring). A model that uses geometric context
loses matches when its positions are wrong.
`rotation`: recall and precision at 3 px of `samcli eval homography` reports, binned by the in-plane rotation of
each pair's homography (the rotation part of its linearisation at the origin).
`attention`: per layer of a SAM, the mean entropy of image 0's self- and cross-attention over its image and group
tokens (8 pairs, padding hidden), against log N' (uniform attention: the layer only adds a mean of all tokens).
"""
from __future__ import annotations

import argparse
import json

import h5py
import numpy as np
import torch

from sam.data.pairs import PairDataset, collate, to_model_input
from sam.eval.baselines import build_matcher
from sam.model import load_sam
from sam.model.encoding import apply_rotary

ROTATION_BINS = ((0, 10), (10, 20), (20, 35), (35, 180))


def _positions(image: dict, mode: str, gen: torch.Generator) -> torch.Tensor:
    k = image["keypoints"]
    if mode == "scrambled":
        return k[:, torch.randperm(k.shape[1], generator=gen)]
    if mode == "centre":
        return torch.zeros_like(k) + image["image_size"][:, None, :].to(k) / 2
    return k


def position_probe(matcher, pairs: str, batch_size: int = 8) -> dict:
    """{mode: {"recall", "precision", "matches"}} for mode in stored / scrambled / centre; matcher(data) ->
    {"matches0" [B, M]} on SAM's input layout (sam.eval.baselines.build_matcher)."""
    ds = PairDataset(pairs)
    out = {}
    for mode in ("stored", "scrambled", "centre"):
        gen = torch.Generator().manual_seed(0)
        found = gt = pred = 0
        for s in range(0, len(ds), batch_size):
            batch = collate([ds[i] for i in range(s, min(s + batch_size, len(ds)))])
            data = to_model_input(batch, mask_padding=True)
            for i in (0, 1):
                data[f"image{i}"]["keypoints"] = _positions(data[f"image{i}"], mode, gen)
            with torch.inference_mode():
                m0 = matcher(data)["matches0"]
            real, gt0 = batch["scores0"] > 0, batch["gt_matches0"]
            gt += int(((gt0 >= 0) & real).sum())
            pred += int(((m0 >= 0) & real).sum())
            found += int(((m0 >= 0) & (m0 == gt0) & real).sum())
        out[mode] = {"recall": 100 * found / max(gt, 1), "precision": 100 * found / max(pred, 1), "matches": pred}
    return out


def in_plane_rotation(H: np.ndarray) -> float:
    """|rotation| in degrees of the similarity closest to H's linear part."""
    A = H[:2, :2] / H[2, 2]
    return abs(float(np.degrees(np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1]))))


def rotation_table(pairs: str, reports: dict[str, str]) -> list[dict]:
    """Per rotation bin: pairs, and per report recall / precision (sums over the bin's pairs, %)."""
    with h5py.File(pairs, "r") as f:
        rot = {k: in_plane_rotation(np.asarray(f["pairs"][k]["H_0to1"])) for k in f["pairs"]}
    per_pair = {name: json.load(open(path))["per_pair"] for name, path in reports.items()}
    rows = []
    for lo, hi in ROTATION_BINS:
        row = {"bin": f"{lo}-{hi}°"}
        for name, pp in per_pair.items():
            sel = [p for p in pp if lo <= rot[p["pair"]] < hi]
            row["pairs"] = len(sel)
            row[name] = (100 * sum(p["n_found"] for p in sel) / max(1, sum(p["n_gt"] for p in sel)),
                         100 * sum(p["n_correct"] for p in sel) / max(1, sum(p["n_pred"] for p in sel)))
        rows.append(row)
    return rows


def attention_entropy(model, data: dict) -> list[dict]:
    """Per layer of `model` on `data` (SAM's input layout): {"self", "cross", "uniform_self", "uniform_cross"}, the
    mean entropy (nats) of image 0's attention rows over its real tokens (rotated as the layer rotates them) and that
    of uniform attention over the real keys. Recomputed from each layer's inputs, so any path of the model will do."""
    rows = []

    def entropy(q, k, query_mask, key_mask):
        logits = (q @ k.transpose(-1, -2)) / q.shape[-1] ** 0.5
        p = logits.masked_fill(~key_mask[:, None, None, :], float("-inf")).softmax(-1)
        h = -(p * p.clamp_min(1e-30).log()).sum(-1).mean(1)  # [B, M']
        return float(h[query_mask].mean())

    def hook(layer, args, kwargs, out):
        x0, x1 = args[:2]
        m0, m1 = (m if m is not None else torch.ones(x.shape[:2], dtype=torch.bool) for m, x in zip(args[2:4], (x0, x1)))
        q0, k0, _ = layer._qkv(x0)
        _, k1, _ = layer._qkv(x1)
        rope0 = kwargs.get("rope0")
        q0s, k0s = (q0, k0) if rope0 is None else (apply_rotary(q0, rope0), apply_rotary(k0, rope0))
        uniform = lambda keys: float((keys.sum(1).float().log()[:, None] * m0).sum() / m0.sum())  # noqa: E731
        rows.append({"self": entropy(q0s, k0s, m0, m0), "cross": entropy(q0, k1, m0, m1),
                     "uniform_self": uniform(m0), "uniform_cross": uniform(m1)})

    handles = [layer.register_forward_hook(hook, with_kwargs=True) for layer in model.layers]
    try:
        with torch.inference_mode():
            model(data)
    finally:
        for h in handles:
            h.remove()
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="probe", required=True)
    p = sub.add_parser("positions")
    p.add_argument("pairs")
    p.add_argument("--matcher", default="sam")
    p.add_argument("--weights")
    r = sub.add_parser("rotation")
    r.add_argument("pairs")
    r.add_argument("reports", nargs="+", help="NAME=report.json")
    t = sub.add_parser("attention")
    t.add_argument("pairs")
    t.add_argument("--weights")
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.probe == "positions":
        for mode, v in position_probe(build_matcher(a.matcher, weights=a.weights), a.pairs).items():
            print(f"{mode:10s} recall {v['recall']:.1f}  precision {v['precision']:.1f}  matches {v['matches']}")
        return
    if a.probe == "attention":
        model, _ = load_sam(a.weights, inference_dtype="float32")
        ds = PairDataset(a.pairs)
        data = to_model_input(collate([ds[i] for i in range(min(8, len(ds)))]), mask_padding=True)
        for i, row in enumerate(attention_entropy(model, data)):
            print(f"layer {i}: self-attention entropy {row['self']:.2f} (uniform {row['uniform_self']:.2f}), "
                  f"cross {row['cross']:.2f} (uniform {row['uniform_cross']:.2f}) nats")
        return
    reports = dict(x.split("=", 1) for x in a.reports)
    print("| in-plane rotation | pairs | " + " | ".join(f"{n} R / P" for n in reports) + " |")
    print("|---" * (2 + len(reports)) + "|")
    for row in rotation_table(a.pairs, reports):
        print(f"| {row['bin']} | {row['pairs']} | " + " | ".join(f"{row[n][0]:.0f} / {row[n][1]:.0f}" for n in reports) + " |")


if __name__ == "__main__":
    main()
