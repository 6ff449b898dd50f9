"""sam.robust: the one home of RANSAC calls, with protocol presets, reproducible results."""
import numpy as np
import pytest

from sam.robust import PRESETS, find_fundamental, find_homography


def _correspondences(n=200, outliers=0.3, seed=0):
    rng = np.random.default_rng(seed)
    H = np.array([[1.1, 0.05, 12.0], [-0.04, 0.95, -7.0], [2e-4, -1e-4, 1.0]])
    p0 = rng.uniform(0, 640, (n, 2))
    q = np.c_[p0, np.ones(n)] @ H.T
    p1 = q[:, :2] / q[:, 2:] + rng.normal(0, 0.3, (n, 2))
    bad = rng.random(n) < outliers
    p1[bad] = rng.uniform(0, 640, (bad.sum(), 2))
    return p0, p1, H, ~bad


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_homography_presets_recover_the_model_and_its_inliers(preset):
    p0, p1, H, good = _correspondences()
    est, inliers = find_homography(p0, p1, 3.0, preset)
    grid = np.stack(np.meshgrid(np.linspace(0, 640, 9), np.linspace(0, 640, 9)), -1).reshape(-1, 2)
    warp = lambda M: (lambda q: q[:, :2] / q[:, 2:])(np.c_[grid, np.ones(len(grid))] @ M.T)  # noqa: E731
    assert np.abs(warp(est) - warp(H)).max() < 1.0, "the model maps the image as the true one does"
    assert (inliers == good).mean() > 0.95
    again = find_homography(p0, p1, 3.0, preset)
    assert np.array_equal(again[1], inliers) and np.array_equal(again[0], est), "seeded: same inputs, same result"


def test_too_few_points_and_unknown_presets():
    p0, p1, _, _ = _correspondences(n=3)
    H, inl = find_homography(p0, p1, 3.0)
    assert H is None and inl.shape == (3,) and not inl.any()
    F, inl = find_fundamental(*_correspondences(n=7)[:2], 1.0)
    assert F is None and inl.shape == (7,)
    with pytest.raises(ValueError, match="unknown robust estimator 'ransac2'"):
        find_homography(p0, p1, 3.0, "ransac2")


def test_fundamental_inliers_satisfy_the_epipolar_constraint():
    p0, p1, _, good = _correspondences(outliers=0.2, seed=1)
    F, inl = find_fundamental(p0, p1, 1.0)
    x0, x1 = np.c_[p0, np.ones(len(p0))], np.c_[p1, np.ones(len(p1))]
    line = x0 @ F.T
    dist = np.abs((x1 * line).sum(1)) / np.linalg.norm(line[:, :2], axis=1)
    assert F.shape == (3, 3) and np.median(dist[inl]) < 1.0 and inl[good].mean() > 0.9
