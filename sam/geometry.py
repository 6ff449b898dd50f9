"""Small geometric helpers shared by data generation, ground truth and evaluation."""
from __future__ import annotations

import numpy as np


def to_homogeneous(points: np.ndarray) -> np.ndarray:
    """[..., 2] -> [..., 3]"""
    return np.concatenate([points, np.ones_like(points[..., :1])], axis=-1)


def warp_points(points: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Apply a 3x3 homography to [N, 2] points. Points mapped to infinity get a huge coordinate."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    projected = to_homogeneous(points) @ np.asarray(H, dtype=np.float64).T
    z = projected[:, 2:3]
    z = np.where(np.abs(z) < 1e-12, 1e-12, z)
    return projected[:, :2] / z


def symmetric_reprojection_distance(kpts0: np.ndarray, kpts1: np.ndarray, H_0to1: np.ndarray) -> np.ndarray:
    """max(|H p0 - p1|, |p0 - H^-1 p1|) for every pair: [M, 2], [N, 2] -> [M, N]."""
    kpts0_in1 = warp_points(kpts0, H_0to1)
    kpts1_in0 = warp_points(kpts1, np.linalg.inv(H_0to1))

    def squared(a, b):  # [M, 2], [N, 2] -> [M, N]; per coordinate: 4x faster than norm over an [M, N, 2] array
        return (a[:, None, 0] - b[None, :, 0]) ** 2 + (a[:, None, 1] - b[None, :, 1]) ** 2

    return np.sqrt(np.maximum(squared(kpts0_in1, kpts1), squared(kpts0, kpts1_in0)))


def matches_from_distance(dist: np.ndarray, positive_px: float = 3.0, negative_px: float = 5.0):
    """Ground-truth assignment from a [M, N] reprojection distance matrix.

    Positive: mutual nearest neighbours closer than `positive_px`. Unmatched (-1): the nearest
    neighbour is farther than `negative_px`. Ignored (-2): everything in between.
    Returns (gt_matches0 [M], gt_matches1 [N]) int64.
    """
    M, N = dist.shape
    gt0 = np.full(M, -1, dtype=np.int64)
    gt1 = np.full(N, -1, dtype=np.int64)
    if M == 0 or N == 0:
        return gt0, gt1
    nn01 = dist.argmin(1)
    nn10 = dist.argmin(0)
    min0 = dist[np.arange(M), nn01]
    min1 = dist[nn10, np.arange(N)]
    gt0[min0 <= negative_px] = -2
    gt1[min1 <= negative_px] = -2
    mutual = nn10[nn01] == np.arange(M)
    positive = mutual & (min0 < positive_px)
    idx0 = np.nonzero(positive)[0]
    gt0[idx0] = nn01[idx0]
    gt1[nn01[idx0]] = idx0
    return gt0, gt1


# Below any keypoint precision and any radius: the descriptor term of `homography_ground_truth` only orders ties.
TIE_BREAK_PX = 1e-3


def homography_ground_truth(kpts0: np.ndarray, kpts1: np.ndarray, H_0to1: np.ndarray, positive_px=3.0,
                            negative_px=5.0, desc0: np.ndarray | None = None, desc1: np.ndarray | None = None):
    """gt_matches0 [M], gt_matches1 [N]: mutual nearest under symmetric reprojection (DESIGN.md).

    Keypoints at one position (SIFT puts one per dominant orientation there) tie, and argmin gives them to the
    first index, whatever their descriptors. With L2-normalised descriptors desc0 [M, D], desc1 [N, D], ties go
    to the most similar descriptors instead: TIE_BREAK_PX * (1 - cosine) / 2 is added to each distance."""
    dist = symmetric_reprojection_distance(kpts0, kpts1, H_0to1)
    if desc0 is not None and desc1 is not None and dist.size:
        cosine = np.asarray(desc0, np.float64) @ np.asarray(desc1, np.float64).T
        dist = dist + TIE_BREAK_PX * (1.0 - cosine) / 2.0
    return matches_from_distance(dist, positive_px, negative_px)


def homography_corner_error(H_est: np.ndarray | None, H_gt: np.ndarray, width: int, height: int) -> float:
    """Mean distance of the four image corners mapped by the estimated and the true homography."""
    if H_est is None:
        return float("inf")
    corners = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], dtype=np.float64)
    return float(np.linalg.norm(warp_points(corners, H_est) - warp_points(corners, H_gt), axis=1).mean())
