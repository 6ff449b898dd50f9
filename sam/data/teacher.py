"""Teacher labels for distillation: a pretrained peer's log-assignment, stored sparsely in the pair file.

`label_pairs` reads a pair h5 (`samcli prepare homography`), runs the full-depth teacher (`sam.peers.
LightGlueTeacher`) on each pair's real keypoints (score > 0; padding is left out) and writes a copy with, per
pair, the teacher's top-k entries of every row and column plus the dustbin:

    teacher_idx0 [M, k] int16   columns of the top-k entries of row i (-1: no target, e.g. padding)
    teacher_logp0 [M, k+1] f16  their log P, then log P[i, dustbin]
    teacher_idx1 [N, k], teacher_logp1 [N, k+1]   the same for columns

A 512-keypoint pair with k = 8 adds ~30 KB. `sam.model.losses.distillation_loss` reads them.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import torch

from ..io.atomic import atomic_output
from .pairs import DEFAULT_IMAGE_SIZE, TEACHER_KEYS, image_sizes, open_pairs

__all__ = ["TEACHER_KEYS", "label_pairs", "sparse_rows", "teacher_targets"]


def sparse_rows(log_p: torch.Tensor, top_k: int) -> tuple[np.ndarray, np.ndarray]:
    """log P [R+1, C+1] (dustbins last) -> (idx [R, k] int16, logp [R, k+1] float16) for the R real rows."""
    body = log_p[:-1, :-1]
    k = min(top_k, body.shape[1])
    vals, idx = body.topk(k, dim=1) if k else (body[:, :0], body[:, :0].long())
    if k < top_k:  # fewer candidates than k: pad with "no entry"
        pad = top_k - k
        vals = torch.cat([vals, vals.new_full((vals.shape[0], pad), -float("inf"))], 1)
        idx = torch.cat([idx, idx.new_full((idx.shape[0], pad), -1)], 1)
    logp = torch.cat([vals, log_p[:-1, -1:]], 1)
    return idx.numpy().astype(np.int16), logp.clamp(min=-60).numpy().astype(np.float16)


def teacher_targets(teacher, pair: dict, top_k: int = 8, sizes=(DEFAULT_IMAGE_SIZE, DEFAULT_IMAGE_SIZE)) -> dict:
    """The four TEACHER_KEYS arrays of one pair (numpy in, numpy out; `sizes`: (W, H) of both views);
    padding rows get idx -1."""
    real0, real1 = pair["scores0"] > 0, pair["scores1"] > 0
    i0, i1 = np.nonzero(real0)[0], np.nonzero(real1)[0]
    M, N = len(real0), len(real1)
    out = {"teacher_idx0": np.full((M, top_k), -1, np.int16), "teacher_logp0": np.full((M, top_k + 1), -60, np.float16),
           "teacher_idx1": np.full((N, top_k), -1, np.int16), "teacher_logp1": np.full((N, top_k + 1), -60, np.float16)}
    if len(i0) == 0 or len(i1) == 0:
        return out
    size0, size1 = sizes
    log_p = teacher.log_assignment(pair["keypoints0"][i0], pair["descriptors0"][i0].astype(np.float32), size0,
                                   pair["keypoints1"][i1], pair["descriptors1"][i1].astype(np.float32), size1)
    for side, rows_of, cols_of, lp in ((0, i0, i1, log_p), (1, i1, i0, log_p.t())):
        idx, logp = sparse_rows(lp, top_k)
        valid = idx >= 0
        full_idx = np.where(valid, cols_of[np.clip(idx, 0, None)], -1).astype(np.int16)  # back to padded indices
        out[f"teacher_idx{side}"][rows_of] = full_idx
        out[f"teacher_logp{side}"][rows_of] = logp
    return out


def label_pairs(data, out, peer: str = "lightglue", top_k: int = 8, overwrite: bool = False, progress=None) -> int:
    """Copy `data` to `out` with teacher labels added to every pair (atomically). Returns pairs labelled."""
    from ..peers import LightGlueTeacher

    data, out = Path(data), Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    if data.resolve() == out.resolve():
        raise ValueError("--out must differ from --data (the input is never modified)")
    with open_pairs(data) as f:
        keys = sorted(f["pairs"].keys())
    teacher = LightGlueTeacher(peer)
    with atomic_output(out) as tmp:
        shutil.copyfile(data, tmp)
        with h5py.File(tmp, "r+") as f:
            f.attrs["teacher"] = peer
            f.attrs["teacher_top_k"] = top_k
            for n, key in enumerate(keys):
                g = f["pairs"][key]
                pair = {k: np.asarray(g[k]) for k in ("keypoints0", "keypoints1", "scores0", "scores1", "descriptors0", "descriptors1")}
                for k, v in teacher_targets(teacher, pair, top_k, image_sizes(g)).items():
                    if k in g:
                        del g[k]
                    g.create_dataset(k, data=v)
                if progress:
                    progress(n + 1, len(keys))
    return len(keys)
