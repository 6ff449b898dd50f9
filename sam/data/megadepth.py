"""MegaDepth (DESIGN.md "MegaDepth"): scene info, pair sampling, the pair index, and a training dataset.

Scene info per scene, as D2-Net's scene_info `.npz`: image_paths, depth_paths (.h5, relative to the dataset
root), intrinsics [N, 3, 3] (COLMAP convention), poses [N, 4, 4] world -> camera and overlap_matrix [N, N]
with overlap(i, j) = |3D points seen in i and j| / |3D points seen in i|. Without scene_info files it is
built from each scene's COLMAP sparse model (`scene_info_from_colmap`).

The index (`samcli prepare megadepth --out INDEX.npz`, no pickles) holds, over all scenes:
  format "sam-megadepth-index", version 1, root (str), config (JSON), skipped (JSON: [[path, reason], ...]),
  scene [N] str, image_paths [N] str, depth_paths [N] str (relative to root), intrinsics [N, 3, 3],
  poses [N, 4, 4], image_sizes [N, 2] (W, H; 0 when unknown), pairs [P, 2] int (rows of the image arrays),
  overlap [P] (min of both directions), scale_ratio [P] (median apparent-size ratio of the shared points, >= 1;
  nan when unknown).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .colmap import ColmapError, find_model, read_model
from .depth import DepthError, check_depth, depth_ground_truth, pixel_K, read_depth, relative_pose, scale_K

INDEX_FORMAT = "sam-megadepth-index"
INDEX_VERSION = 1
IMAGE_DIRS = ("images", "imgs")


@dataclass
class SceneInfo:
    """One scene. Paths are relative to the dataset root; `points` (sorted 3D point ids and the apparent
    size f / z of each in that image) lets `pair_scale_ratio` work without the full matrix."""

    name: str
    image_paths: list
    depth_paths: list
    intrinsics: np.ndarray
    poses: np.ndarray
    overlap: np.ndarray
    image_sizes: np.ndarray | None = None
    scale_ratio: np.ndarray | None = None
    points: list | None = None
    skipped: list = field(default_factory=list)   # [(path, reason)]

    def __len__(self):
        return len(self.image_paths)


# ---------------------------------------------------------------- overlap and scale
def _shared_counts(rows: np.ndarray, cols: np.ndarray, n: int, n_points: int) -> np.ndarray:
    """incidence @ incidence.T for a sparse images x points incidence: scipy when installed, else torch."""
    try:
        import scipy.sparse as sp
    except ImportError:
        sp = None
    if sp is not None:
        inc = sp.csr_matrix((np.ones(len(rows), np.float64), (rows, cols)), shape=(n, n_points))
        return (inc @ inc.T).toarray()
    import warnings

    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch's "sparse support is in beta" notices
        inc = torch.sparse_coo_tensor(torch.from_numpy(np.stack([rows, cols])), torch.ones(len(rows), dtype=torch.float64),
                                      (n, n_points)).coalesce()
        return torch.sparse.mm(inc, inc.t().coalesce()).to_dense().numpy()


def overlap_matrix(point_ids: list) -> np.ndarray:
    """overlap[i, j] = |P_i & P_j| / |P_i| for lists of 3D point ids per image -> [N, N] float (0 for empty P_i)."""
    n = len(point_ids)
    if n == 0:
        return np.zeros((0, 0))
    ids = [np.unique(np.asarray(p, np.int64)) for p in point_ids]
    _, cols = np.unique(np.concatenate(ids), return_inverse=True)
    rows = np.repeat(np.arange(n), [len(p) for p in ids])
    shared = _shared_counts(rows, cols.ravel(), n, int(cols.max()) + 1 if len(cols) else 1)
    seen = np.diag(shared).copy()
    return np.where(seen[:, None] > 0, shared / np.maximum(seen[:, None], 1), 0.0)


def pair_scale_ratio(points_i, points_j) -> float:
    """Median over shared 3D points of max(s_i / s_j, s_j / s_i), s = focal / depth (apparent size).
    points_* = (sorted ids [n], s [n]); nan when nothing is shared."""
    ids_i, s_i = points_i
    ids_j, s_j = points_j
    _, a, b = np.intersect1d(ids_i, ids_j, assume_unique=True, return_indices=True)
    if len(a) == 0:
        return float("nan")
    r = s_i[a] / s_j[b]
    return float(np.median(np.maximum(r, 1 / r)))


# ---------------------------------------------------------------- scene info from COLMAP / D2-Net
def _scene_layout(scene_dir: Path):
    """(model dir, image dirs, depth dir) of a scene: `scene/[dense*/]sparse[/0]`, images in `images/` or
    `imgs/`, depth in `depths/` next to the model (MegaDepth_v1 and COLMAP undistorted layouts)."""
    for base in [scene_dir] + sorted(p for p in scene_dir.glob("dense*") if p.is_dir()):
        for model in (base / "sparse", base / "sparse" / "0", base):
            if find_model(model):
                return model, [base / d for d in IMAGE_DIRS], base / "depths"
    return None


def find_scenes(root: Path, names=None) -> list[tuple[str, Path]]:
    """Scene folders below root that hold a COLMAP model; `names` restricts (and must all exist)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root not found: {root}")
    if names:
        dirs = [root / n for n in names]
        missing = [str(d.name) for d in dirs if not d.is_dir()]
        if missing:
            raise FileNotFoundError(f"scene(s) not found under {root}: {', '.join(missing)}")
    else:
        dirs = sorted(p for p in root.iterdir() if p.is_dir())
    return [(d.name, d) for d in dirs if _scene_layout(d)]


def scene_info_from_colmap(root: Path, scene_dir: Path, name: str | None = None) -> SceneInfo:
    """Scene info from the sparse model; images without a file or a usable depth map are skipped."""
    root, scene_dir = Path(root), Path(scene_dir)
    layout = _scene_layout(scene_dir)
    if layout is None:
        raise ColmapError(f"no COLMAP model in {scene_dir}")
    model_dir, image_dirs, depth_dir = layout
    cameras, images, points3D = read_model(model_dir)
    xyz = {pid: p.xyz for pid, p in points3D.items()}
    paths, depths, Ks, poses, sizes, pts, skipped = [], [], [], [], [], [], []
    for im in sorted(images.values(), key=lambda im: im.name):
        image_path = next((d / im.name for d in image_dirs if (d / im.name).is_file()), None)
        if image_path is None:
            skipped.append((str(image_dirs[0].relative_to(root) / im.name), "image file missing"))
            continue
        depth_path = depth_dir / (Path(im.name).with_suffix(".h5"))
        reason = check_depth(depth_path)
        if reason:
            skipped.append((str(depth_path.relative_to(root)), reason))
            continue
        if im.camera_id not in cameras:
            skipped.append((str(image_path.relative_to(root)), f"unknown camera {im.camera_id}"))
            continue
        cam = cameras[im.camera_id]
        K, T = cam.K(), im.pose()
        ids = np.array(sorted({int(p) for p in im.point3D_ids if p >= 0 and int(p) in xyz}), np.int64)
        if len(ids):
            X = np.stack([xyz[p] for p in ids]) @ T[:3, :3].T + T[:3, 3]
            z = np.maximum(X[:, 2], 1e-9)
            s = 0.5 * (K[0, 0] + K[1, 1]) / z
        else:
            s = np.zeros(0)
        paths.append(str(image_path.relative_to(root)))
        depths.append(str(depth_path.relative_to(root)))
        Ks.append(K)
        poses.append(T)
        sizes.append((cam.width, cam.height))
        pts.append((ids, s))
    n = len(paths)
    return SceneInfo(name or scene_dir.name, paths, depths, np.array(Ks).reshape(n, 3, 3),
                     np.array(poses).reshape(n, 4, 4), overlap_matrix([p[0] for p in pts]),
                     np.array(sizes, np.int64).reshape(n, 2), None, pts, skipped)


def load_scene_info(path, root, trust_pickle: bool = False, check_files: bool = True) -> SceneInfo:
    """A D2-Net scene_info .npz. Its arrays of paths are Python objects (a pickle): they are loaded only with
    `trust_pickle`, since unpickling runs code. Entries without an image or depth path are skipped."""
    path, root = Path(path), Path(root)
    if not path.is_file():
        raise FileNotFoundError(f"scene_info not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except ValueError as e:
        if "pickle" not in str(e).lower():
            raise ValueError(f"not a readable scene_info .npz: {path}") from e
        if not trust_pickle:
            raise ValueError(f"{path} stores Python objects (a pickle, as D2-Net's scene_info files do): "
                             "pass --trust-pickle if you trust where it came from") from e
        with np.load(path, allow_pickle=True) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, EOFError) as e:
        raise ValueError(f"not a readable scene_info .npz: {path}") from e
    for key in ("image_paths", "depth_paths", "intrinsics", "poses", "overlap_matrix"):
        if key not in data:
            raise ValueError(f"{path} has no '{key}': not a D2-Net scene_info file")
    n_all = len(data["image_paths"])
    keep, skipped = [], []
    for i in range(n_all):
        img, dep = data["image_paths"][i], data["depth_paths"][i]
        if img is None or dep is None or str(img) in ("", "None") or str(dep) in ("", "None"):
            continue  # D2-Net marks images without depth this way: not an error
        if check_files:
            if not (root / str(img)).is_file():
                skipped.append((str(img), "image file missing"))
                continue
            reason = check_depth(root / str(dep))
            if reason:
                skipped.append((str(dep), reason))
                continue
        keep.append(i)
    keep = np.array(keep, np.int64)
    ov = np.asarray(data["overlap_matrix"], np.float64)[np.ix_(keep, keep)]
    sr = data.get("scale_ratio_matrix")
    sr = np.asarray(sr, np.float64)[np.ix_(keep, keep)] if sr is not None and np.asarray(sr).ndim == 2 else None
    Ks = np.stack([np.asarray(data["intrinsics"][i], np.float64).reshape(3, 3) for i in keep]) if len(keep) else np.zeros((0, 3, 3))
    Ts = np.stack([np.asarray(data["poses"][i], np.float64).reshape(4, 4) for i in keep]) if len(keep) else np.zeros((0, 4, 4))
    sizes = None
    if "image_sizes" in data:
        sizes = np.asarray(data["image_sizes"], np.int64).reshape(-1, 2)[keep]
    return SceneInfo(path.stem, [str(data["image_paths"][i]) for i in keep], [str(data["depth_paths"][i]) for i in keep],
                     Ks, Ts, ov, sizes, sr, None, skipped)


def save_scene_info(path, info: SceneInfo) -> None:
    """Write a scene_info .npz (string arrays, no pickle) readable by `load_scene_info` and by D2-Net-style
    loaders (`np.load(path, allow_pickle=True)`)."""
    from ..io.atomic import atomic_output

    arrays = {"image_paths": np.array(info.image_paths, dtype=str), "depth_paths": np.array(info.depth_paths, dtype=str),
              "intrinsics": info.intrinsics, "poses": info.poses, "overlap_matrix": info.overlap}
    if info.image_sizes is not None:
        arrays["image_sizes"] = info.image_sizes
    if info.points is not None:
        n = len(info)
        arrays["scale_ratio_matrix"] = np.array([[1.0 if i == j else pair_scale_ratio(info.points[i], info.points[j])
                                                  for j in range(n)] for i in range(n)]).reshape(n, n)
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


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
    from ..io.atomic import atomic_output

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


# ---------------------------------------------------------------- the dataset
def load_view(root: Path, image_path: str, K: np.ndarray, long_side: int | None):
    """(gray image resized so that its long side is `long_side`, pixel intrinsics of it, (sx, sy))."""
    from ..io.images import read_image, resize_long_side

    img = read_image(Path(root) / image_path, grayscale=True)
    h, w = img.shape
    small, _ = resize_long_side(img, long_side)
    sx, sy = small.shape[1] / w, small.shape[0] / h
    return small, pixel_K(scale_K(K, sx, sy)), (sx, sy)


class MegaDepthDataset:
    """Pairs of a MegaDepth index as training items, in sam.data.pairs.PairDataset's format:
    keypoints0/1 [K, 2] (pixels of the resized images), scores0/1 [K], descriptors0/1 [K, D], gt_matches0/1 [K]
    (-1 unmatched, -2 ignored), image_size [2] (W, H of image 0) plus image_size0/1, K0/K1 [3, 3] pixel
    intrinsics of the resized images, T_0to1 [4, 4], overlap. Every image is padded to `num_keypoints` with
    random keypoints (score 0), so items stack.

    Features come from an hloc features.h5 `cache` (keypoints in original pixels, extracted at `long_side`)
    when it has the image, else they are extracted on the fly. A pair whose image or depth cannot be read is
    reported (`self.failures`, a warning) and replaced by the next pair.
    """

    def __init__(self, index, root=None, long_side: int | None = 960, num_keypoints: int = 1024,
                 features: str = "rootsift", cache=None, max_pairs: int | None = None,
                 superpoint_weights: str | None = None, positive_px: float = 3.0, negative_px: float = 5.0,
                 depth_tolerance: float = 0.2, seed: int = 0):
        from ..features import build_extractor

        self.index_path = str(index)
        data = read_index(index)
        self.root = Path(root or data["root"])
        if not self.root.is_dir():
            raise FileNotFoundError(f"MegaDepth root not found: {self.root} (pass data.megadepth.root)")
        self.data = data
        self.pairs = data["pairs"][:max_pairs] if max_pairs else data["pairs"]
        if len(self.pairs) == 0:
            raise ValueError(f"{index} holds no pairs")
        self.long_side, self.num_keypoints = long_side, int(num_keypoints)
        self.gt = dict(positive_px=positive_px, negative_px=negative_px, depth_tolerance=depth_tolerance)
        self.seed = seed
        self.extractor = build_extractor(features, num_keypoints, superpoint_weights)
        self.cache = str(cache) if cache else None
        self._cache_file = None
        if self.cache:
            from ..io.hloc import root_attrs

            attrs = root_attrs(self.cache)
            if attrs and (attrs.get("features") not in (None, features) or
                          int(attrs.get("long_side", long_side or 0)) != int(long_side or 0)):
                raise ValueError(f"feature cache {self.cache} holds {attrs.get('features')} at long side "
                                 f"{attrs.get('long_side')}, not {features} at {long_side}")
        self.attrs = {"features": features, "descriptor_dim": self.extractor.descriptor_dim,
                      "num_keypoints": self.num_keypoints, "format": "megadepth"}
        self.failures: list[tuple[int, str]] = []

    def __len__(self):
        return len(self.pairs)

    def _features(self, name: str, image: np.ndarray, scale):
        from ..features import Features
        from ..io.hloc import feature_group_status, open_h5, read_feature_arrays

        if self.cache and Path(self.cache).is_file():
            if self._cache_file is None:
                self._cache_file = open_h5(self.cache)
            if feature_group_status(self._cache_file, name)[0]:
                f = Features(**read_feature_arrays(self._cache_file, name))
                kpts = (f.keypoints + 0.5) * np.array(scale, np.float32) - 0.5
                return Features(kpts.astype(np.float32), f.scores, f.descriptors, (image.shape[1], image.shape[0]))
        return self.extractor.extract(image)

    def load_pair(self, i: int) -> dict:
        """Item i, raising ImageError / DepthError when a file is bad."""
        import torch

        d = self.data
        a, b = (int(x) for x in self.pairs[i])
        rng = np.random.default_rng([self.seed, i])
        views = []
        for k in (a, b):
            img, K, scale = load_view(self.root, str(d["image_paths"][k]), d["intrinsics"][k], self.long_side)
            depth = read_depth(self.root / str(d["depth_paths"][k]))
            f = self._features(str(d["image_paths"][k]), img, scale)
            f = self.extractor.pad(img, f, self.num_keypoints, rng)
            if len(f) > self.num_keypoints:  # a cache written with more keypoints: keep the strongest
                keep = np.argsort(-f.scores, kind="stable")[: self.num_keypoints]
                f = type(f)(f.keypoints[keep], f.scores[keep], f.descriptors[keep], f.image_size)
            views.append((img, K, depth, f))
        (img0, K0, depth0, f0), (img1, K1, depth1, f1) = views
        T = relative_pose(d["poses"][a], d["poses"][b])
        size0, size1 = (img0.shape[1], img0.shape[0]), (img1.shape[1], img1.shape[0])
        gt0, gt1 = depth_ground_truth(f0.keypoints, f1.keypoints, depth0, depth1, K0, K1, T, size0, size1,
                                      depth0.shape[1] / size0[0], depth1.shape[1] / size1[0], **self.gt)
        t = lambda x, dt=torch.float32: torch.as_tensor(np.asarray(x), dtype=dt)  # noqa: E731
        return {"keypoints0": t(f0.keypoints), "keypoints1": t(f1.keypoints), "scores0": t(f0.scores),
                "scores1": t(f1.scores), "descriptors0": t(f0.descriptors), "descriptors1": t(f1.descriptors),
                "gt_matches0": t(gt0, torch.long), "gt_matches1": t(gt1, torch.long),
                "image_size": t(size0), "image_size0": t(size0), "image_size1": t(size1),
                "K0": t(K0), "K1": t(K1), "T_0to1": t(T), "overlap": t(float(d["overlap"][i]))}

    def __getitem__(self, i: int) -> dict:
        import warnings

        from ..io.images import ImageError

        for attempt in range(min(len(self), 20)):
            j = (i + attempt) % len(self)
            try:
                return self.load_pair(j)
            except (ImageError, DepthError) as e:
                self.failures.append((j, str(e)))
                warnings.warn(f"MegaDepth pair {j} skipped: {e}", RuntimeWarning, stacklevel=2)
        raise RuntimeError(f"{self.index_path}: 20 pairs in a row from {i} have unreadable images or depth "
                           f"(last: {self.failures[-1][1]})")


def cache_features(index, out, root=None, long_side: int | None = 960, num_keypoints: int = 1024,
                   features: str = "rootsift", superpoint_weights: str | None = None, progress=None) -> dict:
    """Extract the features of every image of the index once, into an hloc features.h5 (atomically;
    keypoints in original pixels; root attrs features, long_side, num_keypoints)."""
    import h5py

    from ..features import build_extractor
    from ..io.atomic import atomic_output
    from ..io.hloc import features_to_datasets
    from ..io.images import ImageError

    data = read_index(index)
    root = Path(root or data["root"])
    extractor = build_extractor(features, num_keypoints, superpoint_weights)
    failed = []
    with atomic_output(out) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(features=features, long_side=int(long_side or 0), num_keypoints=int(num_keypoints))
        first = {}
        for k, name in enumerate(map(str, data["image_paths"])):
            first.setdefault(name, k)
        for name, k in sorted(first.items()):
            try:
                img, _, (sx, sy) = load_view(root, name, data["intrinsics"][k], long_side)
            except ImageError as e:
                failed.append((name, str(e)))
                continue
            feats = extractor.extract(img)
            size = (round(img.shape[1] / sx), round(img.shape[0] / sy))
            kpts = (feats.keypoints + 0.5) / np.array([sx, sy], np.float32) - 0.5  # pixel centres, original image
            feats = type(feats)(kpts.astype(np.float32), feats.scores, feats.descriptors, size)
            g = f.create_group(name)
            for key, value in features_to_datasets(feats).items():
                g.create_dataset(key, data=value)
            if progress:
                progress()
    return {"images": len(first), "failed": failed}
