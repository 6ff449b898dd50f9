"""Calibrate `nn_init` for a feature type from a pair file: descriptor cosines of true matches and of the
best wrong candidate, and the score scale / dustbin that put the untrained SAM at mutual-NN quality.

    python tools/calibrate_nn_init.py data/homography/train.h5 [--scale 50] [--max-pairs 200]

The initial point score is alpha/sqrt(C) * <d0, d1> (orthogonal projections, zero residual branches), so
alpha = scale * sqrt(C) makes it `scale` x the cosine, and the dustbin sits between the two medians.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from sam.data.pairs import PairDataset


def cosines(path, max_pairs: int):
    ds = PairDataset(path, max_pairs)
    true, wrong = [], []
    for i in range(len(ds)):
        p = ds[i]
        d0 = p["descriptors0"].numpy()
        d1 = p["descriptors1"].numpy()
        d0 /= np.linalg.norm(d0, axis=1, keepdims=True) + 1e-8
        d1 /= np.linalg.norm(d1, axis=1, keepdims=True) + 1e-8
        gt = p["gt_matches0"].numpy()
        real = (p["scores0"].numpy() > 0)
        sim = d0 @ d1.T
        for a in np.nonzero((gt >= 0) & real)[0]:
            true.append(sim[a, gt[a]])
            row = sim[a].copy()
            row[gt[a]] = -np.inf
            wrong.append(row.max())
    return np.array(true), np.array(wrong), ds.attrs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs")
    ap.add_argument("--scale", type=float, default=50.0)
    ap.add_argument("--max-pairs", type=int, default=200)
    ap.add_argument("--dim", type=int, default=128, help="model width C")
    a = ap.parse_args()
    true, wrong, attrs = cosines(a.pairs, a.max_pairs)
    mt, mw = float(np.median(true)), float(np.median(wrong))
    print(f"features {attrs.get('features')}: {len(true)} true matches, cosine median {mt:.3f} "
          f"(best wrong candidate {mw:.3f})")
    print(f"model.alpha_init={a.scale * math.sqrt(a.dim):.1f} model.dustbin_init={a.scale * (mt + mw) / 2:.1f}")


if __name__ == "__main__":
    main()
