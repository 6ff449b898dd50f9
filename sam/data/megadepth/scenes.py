"""MegaDepth scenes (DESIGN.md "MegaDepth"): SceneInfo, the overlap and scale of image pairs, and scene info
read from D2-Net's scene_info `.npz` or built from a scene's COLMAP sparse model (`scene_info_from_colmap`).

Scene info per scene, as D2-Net's: image_paths, depth_paths (.h5, relative to the dataset root), intrinsics
[N, 3, 3] (COLMAP convention), poses [N, 4, 4] world -> camera and overlap_matrix [N, N] with
overlap(i, j) = |3D points seen in i and j| / |3D points seen in i|.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..colmap import ColmapError, find_model, read_model
from ..depth import check_depth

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
    views, xyz = read_model(model_dir)
    paths, depths, Ks, poses, sizes, pts, skipped = [], [], [], [], [], [], []
    for view in views:
        image_path = next((d / view.name for d in image_dirs if (d / view.name).is_file()), None)
        if image_path is None:
            skipped.append((str(image_dirs[0].relative_to(root) / view.name), "image file missing"))
            continue
        depth_path = depth_dir / (Path(view.name).with_suffix(".h5"))
        reason = check_depth(depth_path)
        if reason:
            skipped.append((str(depth_path.relative_to(root)), reason))
            continue
        K, T = view.K, view.pose
        ids = np.array(sorted({int(p) for p in view.point3D_ids if int(p) in xyz}), np.int64)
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
        sizes.append(view.size)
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
    from ...io.atomic import atomic_output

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


