"""The MegaDepth pair index (`samcli prepare megadepth --out INDEX.npz`, no pickles): pairs sampled per scene
by overlap, over all scenes. It holds:
  format "sam-megadepth-index", version 1, root (str), config (JSON), skipped (JSON: [[path, reason], ...]),
  scene [N] str, image_paths [N] str, depth_paths [N] str (relative to root), intrinsics [N, 3, 3],
  poses [N, 4, 4], image_sizes [N, 2] (W, H; 0 when unknown), pairs [P, 2] int (rows of the image arrays),
  overlap [P] (min of both directions), scale_ratio [P] (median apparent-size ratio of the shared points, >= 1;
  nan when unknown).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .scenes import SceneInfo, find_scenes, load_scene_info, pair_scale_ratio, scene_info_from_colmap

INDEX_FORMAT = "sam-megadepth-index"
INDEX_VERSION = 1


# ---------------------------------------------------------------- pair sampling
def sample_pairs(info: SceneInfo, n: int, overlap_range=(0.1, 0.7), bins: int = 3, rng=None,
                 max_scale_ratio: float | None = None) -> list[tuple[int, int, float, float]]:
    """Up to n pairs (i, j, overlap, scale ratio), i < j, with min(overlap[i, j], overlap[j, i]) in (lo, hi],
    drawn evenly from `bins` equal-width overlap bins (a bin short of pairs leaves its share to the others)."""
    rng = rng or np.random.default_rng(0)
    lo, hi = overlap_range
    ov = np.minimum(info.overlap, info.overlap.T)
    iu, ju = np.triu_indices(len(info), 1)
    o = ov[iu, ju]
    ok = (o > lo) & (o <= hi)
    iu, ju, o = iu[ok], ju[ok], o[ok]
    edges = np.linspace(lo, hi, bins + 1)
    which = np.clip(np.searchsorted(edges, o, side="left") - 1, 0, bins - 1)
    pools = [list(rng.permutation(np.nonzero(which == b)[0])) for b in range(bins)]

    def scale(k):
        if info.scale_ratio is not None:
            return float(info.scale_ratio[iu[k], ju[k]])
        if info.points is not None:
            return pair_scale_ratio(info.points[iu[k]], info.points[ju[k]])
        return float("nan")

    chosen = []
    quotas = [n // bins + (1 if b < n % bins else 0) for b in range(bins)]
    while True:
        for b in range(bins):
            while quotas[b] > 0 and pools[b]:
                k = pools[b].pop()
                s = scale(k)
                if max_scale_ratio is not None and np.isfinite(s) and s > max_scale_ratio:
                    continue
                chosen.append((int(iu[k]), int(ju[k]), float(o[k]), s))
                quotas[b] -= 1
        missing = n - len(chosen)
        open_bins = [b for b in range(bins) if pools[b]]
        if missing <= 0 or not open_bins:
            break
        quotas = [0] * bins  # the bins that ran short hand their share to those that still have pairs
        for r in range(missing):
            quotas[open_bins[r % len(open_bins)]] += 1
    return chosen[:n]


# ---------------------------------------------------------------- the index
def build_index(scenes: list[SceneInfo], root, pairs_per_scene: int, overlap_range=(0.1, 0.7), bins: int = 3,
                seed: int = 0, max_scale_ratio: float | None = None, progress=None) -> dict:
    """All scenes' images and their sampled pairs as flat arrays (see the module docstring)."""
    arrays = {k: [] for k in ("scene", "image_paths", "depth_paths", "intrinsics", "poses", "image_sizes")}
    pairs, overlaps, scales, skipped, empty = [], [], [], [], []
    offset = 0
    for s_idx, info in enumerate(scenes):
        skipped += [list(x) for x in info.skipped]
        rng = np.random.default_rng([seed, s_idx])
        chosen = sample_pairs(info, pairs_per_scene, overlap_range, bins, rng, max_scale_ratio)
        if not chosen:
            empty.append(info.name)
        used = sorted({i for c in chosen for i in c[:2]})
        remap = {i: offset + k for k, i in enumerate(used)}
        for i in used:
            arrays["scene"].append(info.name)
            arrays["image_paths"].append(info.image_paths[i])
            arrays["depth_paths"].append(info.depth_paths[i])
            arrays["intrinsics"].append(info.intrinsics[i])
            arrays["poses"].append(info.poses[i])
            arrays["image_sizes"].append(info.image_sizes[i] if info.image_sizes is not None else (0, 0))
        for i, j, o, s in chosen:
            pairs.append((remap[i], remap[j]))
            overlaps.append(o)
            scales.append(s)
        offset += len(used)
        if progress:
            progress(info.name, len(chosen))
    n = len(arrays["image_paths"])
    config = {"overlap": list(overlap_range), "pairs_per_scene": pairs_per_scene, "bins": bins, "seed": seed,
              "max_scale_ratio": max_scale_ratio}
    return {"format": np.array(INDEX_FORMAT), "version": np.array(INDEX_VERSION), "root": np.array(str(Path(root).resolve())),
            "config": np.array(json.dumps(config)), "skipped": np.array(json.dumps(skipped)),
            "empty_scenes": np.array(json.dumps(empty)),
            "scene": np.array(arrays["scene"], dtype=str).reshape(n), "image_paths": np.array(arrays["image_paths"], dtype=str).reshape(n),
            "depth_paths": np.array(arrays["depth_paths"], dtype=str).reshape(n),
            "intrinsics": np.array(arrays["intrinsics"], np.float64).reshape(n, 3, 3),
            "poses": np.array(arrays["poses"], np.float64).reshape(n, 4, 4),
            "image_sizes": np.array(arrays["image_sizes"], np.int64).reshape(n, 2),
            "pairs": np.array(pairs, np.int64).reshape(-1, 2), "overlap": np.array(overlaps, np.float64),
            "scale_ratio": np.array(scales, np.float64)}


def write_index(path, index: dict) -> Path:
    from ...io.atomic import atomic_output

    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"the index is an .npz file, not '{path.suffix}': {path}")
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **index)
    return path


def read_index(path) -> dict:
    """The index as a dict of arrays (config, skipped, empty_scenes parsed from JSON). ValueError if foreign."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"MegaDepth index not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path} is not a readable MegaDepth index (.npz)") from e
    if str(data.get("format", "")) != INDEX_FORMAT or int(data.get("version", -1)) != INDEX_VERSION:
        raise ValueError(f"{path} is not a SAM MegaDepth index (format {INDEX_FORMAT} v{INDEX_VERSION})")
    for k in ("config", "skipped", "empty_scenes"):
        data[k] = json.loads(str(data[k]))
    data["root"] = str(data["root"])
    return data


def prepare_megadepth(root, out, scene_info_dir=None, overlap_range=(0.1, 0.7), pairs_per_scene: int = 200,
                      scenes=None, bins: int = 3, seed: int = 0, max_scale_ratio: float | None = None,
                      trust_pickle: bool = False, overwrite: bool = False, on_start=None, progress=None) -> dict:
    """Scene info (from scene_info .npz files or COLMAP models) -> sampled pairs -> the index at `out`.
    on_start(n_scenes) is called once the scenes are known, progress(scene, n_pairs) after each."""
    root, out = Path(root), Path(out)
    lo, hi = overlap_range
    if not 0 <= lo < hi <= 1:
        raise ValueError(f"--overlap needs 0 <= lo < hi <= 1, got {lo} {hi}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root not found: {root}")
    infos, failed = [], []
    if scene_info_dir:
        folder = Path(scene_info_dir)
        if not folder.is_dir():
            raise FileNotFoundError(f"scene_info folder not found: {folder}")
        files = sorted(folder.glob("*.npz"))
        if scenes:
            wanted = set(scenes)
            files = [f for f in files if f.stem in wanted or f.stem.split(".")[0].split("_")[0] in wanted]
        if not files:
            raise FileNotFoundError(f"no scene_info .npz files in {folder}" + (f" for scenes {', '.join(scenes)}" if scenes else ""))
        sources = [(f.stem, f) for f in files]
    else:
        sources = find_scenes(root, scenes)
        if not sources:
            raise FileNotFoundError(f"no scene with a COLMAP sparse model below {root} (and no --scene-info given)")
    if on_start:
        on_start(len(sources))
    def load(name, src):
        if scene_info_dir:
            return load_scene_info(src, root, trust_pickle)
        return scene_info_from_colmap(root, src, name)

    for name, src in sources:
        try:
            info = load(name, src)
        except (ValueError, OSError) as e:  # one bad scene is reported, the others go on
            if "--trust-pickle" in str(e):
                raise
            failed.append((name, str(e).splitlines()[0]))
            if progress:
                progress(name, 0)
            continue
        infos.append(info)
    if not infos:
        raise ValueError(f"no usable scene: {'; '.join(f'{n}: {r}' for n, r in failed)}")
    counts = {}
    index = build_index(infos, root, pairs_per_scene, overlap_range, bins, seed, max_scale_ratio,
                        progress=lambda name, k: (counts.__setitem__(name, k), progress(name, k) if progress else None))
    if len(index["pairs"]) == 0:
        raise ValueError(f"no pair with overlap in ({lo}, {hi}] in {len(infos)} scene(s): nothing written")
    write_index(out, index)
    return {"scenes": len(infos), "images": int(len(index["image_paths"])), "pairs": int(len(index["pairs"])),
            "pairs_per_scene": counts, "skipped": json.loads(str(index["skipped"])), "failed_scenes": failed,
            "empty_scenes": json.loads(str(index["empty_scenes"]))}


