"""Depth pairs of a MegaDepth-layout index written as a pair file (`samcli prepare depth-pairs`).

The pair file is the training contract shared with homography pairs (sam.data.prepare, schema version 1), so
that `samcli prepare teacher` labels depth pairs as it labels homography pairs and `samcli train` can mix both.
Per pair the group holds the keys that both kinds share (keypoints0/1, scores0/1, descriptors0/1 float16,
gt_matches0/1 from depth: -1 unmatched, -2 ignored; scales0/1, oris0/1 for SIFT) plus the depth ground truth instead of `H_0to1`:
`T_0to1` (4,4), `K0`/`K1` (3,3) pixel intrinsics of the resized views, `image_size0/1` (W, H), and attrs
`image0` / `image1` (image paths in the index) and `overlap`. Root attrs add `format` = "depth" and `index`.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from ...cancel import check_cancelled
from ...io.atomic import atomic_output
from ..pairs import DEPTH_KEYS
from ..prepare import SCHEMA_VERSION, SHAPE_KEYS


def write_depth_pairs(dataset, out, overwrite: bool = False, progress=None) -> dict:
    """Every pair of `dataset` (a sam.data.megadepth.MegaDepthDataset) into the pair file `out`, atomically.

    A pair whose image or depth cannot be read is left out and reported. Returns counts."""
    from ...io.images import ImageError
    from ..depth import DepthError

    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    paths = dataset.data["image_paths"]
    written, failed = 0, []
    with atomic_output(out) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, format="depth", index=dataset.index_path,
                       features=dataset.attrs["features"], num_keypoints=dataset.num_keypoints,
                       descriptor_dim=dataset.attrs["descriptor_dim"], seed=dataset.seed,
                       sampler=json.dumps({"long_side": dataset.long_side, **dataset.gt}), split="train")
        group = f.create_group("pairs")
        for i in range(len(dataset)):
            check_cancelled()
            try:
                item = dataset.load_pair(i)
            except (ImageError, DepthError) as e:
                failed.append((i, str(e)))
                continue
            g = group.create_group(f"{i:07d}")
            for k in ("keypoints0", "keypoints1", "scores0", "scores1", "gt_matches0", "gt_matches1", *DEPTH_KEYS,
                      *(k for k in SHAPE_KEYS if k in item)):
                g.create_dataset(k, data=item[k].numpy())
            for k in ("descriptors0", "descriptors1"):
                g.create_dataset(k, data=item[k].numpy().astype(np.float16))
            a, b = (int(x) for x in dataset.pairs[i])
            g.attrs.update(image0=str(paths[a]), image1=str(paths[b]), overlap=float(item["overlap"]))
            g.attrs["source"] = str(paths[a]).split("/")[0]  # the scene: what a hold-out splits by
            written += 1
            if progress:
                progress()
        if written == 0:
            raise ValueError(f"{dataset.index_path}: no readable pair, nothing written")
    return {"pairs": written, "failed": failed}
