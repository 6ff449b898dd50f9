"""Ground truth from depth and pose (DESIGN.md "MegaDepth"): keypoints are lifted with their depth, moved
by the relative pose and projected into the other view, both ways.

Conventions: keypoints are OpenCV pixels (the centre of the top-left pixel is (0, 0)); intrinsics K are
COLMAP's (the top-left *corner* is (0, 0), so cx ~ W / 2), as in MegaDepth's models and D2-Net's scene_info;
`pixel_K` converts. Depth maps hold z in the camera frame, 0 (or non-finite) where unknown.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

UNMATCHED, IGNORED = -1, -2


class DepthError(ValueError):
    """A depth file that is missing, truncated or not a MegaDepth depth h5."""


def read_depth(path) -> np.ndarray:
    """[H, W] float32 depth of a MegaDepth `.h5` (dataset "depth"); DepthError for anything else."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise DepthError(f"depth file not found: {path}")
    try:
        with h5py.File(path, "r") as f:
            if "depth" not in f:
                raise DepthError(f"{path} has no 'depth' dataset")
            depth = np.asarray(f["depth"][()], dtype=np.float32)
    except DepthError:
        raise
    except Exception as e:  # h5py raises OSError, KeyError, ValueError... for damaged files
        raise DepthError(f"corrupt depth file: {path}") from e
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise DepthError(f"depth in {path} has shape {depth.shape}, expected (H, W)")
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)


def check_depth(path) -> str | None:
    """Why the depth file cannot be used (cheap: header and shape only), or None when it looks fine."""
    import h5py

    path = Path(path)
    if not path.is_file():
        return "depth file missing"
    try:
        with h5py.File(path, "r") as f:
            if "depth" not in f:
                return "no 'depth' dataset"
            shape = f["depth"].shape
            if len(shape) not in (2, 3) or min(shape[:2]) < 2:
                return f"depth of shape {shape}"
            f["depth"][0, 0]  # reads one chunk: catches files cut short
    except Exception:
        return "corrupt depth file"
    return None


def pixel_K(K: np.ndarray) -> np.ndarray:
    """COLMAP intrinsics -> intrinsics for OpenCV pixel coordinates (principal point - 0.5)."""
    K = np.array(K, dtype=np.float64)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K


def scale_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """COLMAP intrinsics of the image resized by (sx, sy)."""
    return np.diag([sx, sy, 1.0]) @ np.asarray(K, dtype=np.float64)


def relative_pose(T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """T_0to1 = T1 T0^-1 from world -> camera poses [4, 4]."""
    return np.asarray(T1, np.float64) @ np.linalg.inv(np.asarray(T0, np.float64))


def sample_depth(depth: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear depth at [N, 2] pixel positions of the depth map; valid only where all four neighbours
    are known (so depth edges and holes are never blended). -> (depth [N], valid [N])."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    h, w = depth.shape
    x, y = pts[:, 0], pts[:, 1]
    inside = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    x = np.where(inside, x, 0.0)
    y = np.where(inside, y, 0.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    ax, ay = x - x0, y - y0
    d00, d01 = depth[y0, x0], depth[y0, x0 + 1]
    d10, d11 = depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]
    valid = inside & (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)
    d = (1 - ay) * ((1 - ax) * d00 + ax * d01) + ay * ((1 - ax) * d10 + ax * d11)
    return np.where(valid, d, 0.0), valid


def project(kpts, depth_i, K_i, K_j, T_itoj, depth_j, size_j, depth_scale_i=1.0, depth_scale_j=1.0,
            depth_tolerance: float = 0.2):
    """Keypoints of view i in view j.

    kpts [N, 2] pixels of image i; K_i, K_j pixel intrinsics (`pixel_K`) of the images as used; T_itoj [4, 4];
    depth maps of any resolution, `depth_scale` = depth-map width / image width; size_j (W, H).
    Returns (kpts_in_j [N, 2] (inf behind the camera), valid_i [N] (known depth in i),
    visible [N] (valid_i, in front of j, inside j, and the depth of j agrees within `depth_tolerance`
    relative: not occluded)).
    """
    kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
    d_i, valid_i = sample_depth(depth_i, (kpts + 0.5) * depth_scale_i - 0.5)
    rays = np.concatenate([kpts, np.ones_like(kpts[:, :1])], 1) @ np.linalg.inv(K_i).T
    X_j = (rays * d_i[:, None]) @ T_itoj[:3, :3].T + T_itoj[:3, 3]
    z = X_j[:, 2]
    front = valid_i & (z > 1e-9)
    uv = X_j @ np.asarray(K_j, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        p = uv[:, :2] / np.where(front, z, 1.0)[:, None]
    p[~front] = np.inf
    w, h = size_j
    inside = front & (p[:, 0] >= -0.5) & (p[:, 1] >= -0.5) & (p[:, 0] <= w - 0.5) & (p[:, 1] <= h - 0.5)
    d_j, valid_j = sample_depth(depth_j, (np.where(inside[:, None], p, 0.0) + 0.5) * depth_scale_j - 0.5)
    with np.errstate(divide="ignore", invalid="ignore"):
        consistent = valid_j & (np.abs(z - d_j) <= depth_tolerance * np.where(valid_j, d_j, 1.0))
    return p, valid_i, inside & consistent


def depth_ground_truth(kpts0, kpts1, depth0, depth1, K0, K1, T_0to1, size0, size1, depth_scale0=1.0,
                       depth_scale1=1.0, positive_px: float = 3.0, negative_px: float = 5.0,
                       depth_tolerance: float = 0.2):
    """gt_matches0 [M], gt_matches1 [N] (int64) from depth and pose.

    Positive: visible both ways and mutual nearest under max(|P01 k0 - k1|, |k0 - P10 k1|) < positive_px.
    Unmatched (-1): known depth and the projection is farther than negative_px from every keypoint of the
    other view (also when it leaves the image or is occluded). Ignored (-2): everything else (unknown depth,
    or a near miss between the two thresholds). K0/K1 are pixel intrinsics (`pixel_K`) of the images used.
    """
    kpts0 = np.asarray(kpts0, np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, np.float64).reshape(-1, 2)
    M, N = len(kpts0), len(kpts1)
    T_0to1 = np.asarray(T_0to1, np.float64)
    p01, valid0, vis0 = project(kpts0, depth0, K0, K1, T_0to1, depth1, size1, depth_scale0, depth_scale1, depth_tolerance)
    p10, valid1, vis1 = project(kpts1, depth1, K1, K0, np.linalg.inv(T_0to1), depth0, size0, depth_scale1,
                                depth_scale0, depth_tolerance)
    gt0 = np.full(M, IGNORED, np.int64)
    gt1 = np.full(N, IGNORED, np.int64)
    if M == 0 or N == 0:
        gt0[valid0] = UNMATCHED
        gt1[valid1] = UNMATCHED
        return gt0, gt1
    with np.errstate(invalid="ignore"):
        d01 = np.linalg.norm(p01[:, None] - kpts1[None], axis=-1)   # [M, N], inf for points behind camera 1
        d10 = np.linalg.norm(kpts0[:, None] - p10[None], axis=-1)
    d01 = np.nan_to_num(d01, nan=np.inf)
    d10 = np.nan_to_num(d10, nan=np.inf)
    dist = np.where(vis0[:, None] & vis1[None], np.maximum(d01, d10), np.inf)
    nn01, nn10 = dist.argmin(1), dist.argmin(0)
    mutual = nn10[nn01] == np.arange(M)
    positive = mutual & (dist[np.arange(M), nn01] < positive_px)
    idx0 = np.nonzero(positive)[0]
    gt0[valid0 & (d01.min(1) > negative_px)] = UNMATCHED
    gt1[valid1 & (d10.min(0) > negative_px)] = UNMATCHED
    gt0[idx0] = nn01[idx0]
    gt1[nn01[idx0]] = idx0
    return gt0, gt1
