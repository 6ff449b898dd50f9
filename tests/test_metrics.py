"""Metric functions against hand-computed cases."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sam.eval.homography import estimate_homography
from sam.eval.metrics import pair_match_counts, summarize
from sam.eval.metrics import (approximate_auc, f1_score, homography_match_correctness, homography_match_counts,
                              mean_matching_accuracy, pose_auc, reprojection_errors, symmetric_match_errors)
from sam.geometry import homography_corner_error


def test_exact_auc_of_known_errors():
    # recall curve through (0,0) (1,.25) (2,.5) (3,.75) (4,1) then flat: area 3.0 up to 5, 0.75 up to 2.5
    assert pose_auc([4, 2, 1, 3], [5, 2.5]) == pytest.approx([0.6, 0.3])
    # a failure (inf) only counts in the denominator: (0,0) (1,.5) flat to 2 -> 0.75 / 2
    assert pose_auc([1.0, np.inf], [2]) == pytest.approx([0.375])
    assert pose_auc([], [5]) == [0.0]


def test_approximate_auc_of_known_errors():
    errors = [1, 2, 3, 4, 6, 12]
    # bins at 5 and 10 px: 4/6 and 5/6 below them
    assert approximate_auc(errors, [5, 10]) == pytest.approx([4 / 6, 0.75])
    # exact: trapezoids through (0,0) (1,1/6) (2,2/6) (3,3/6) (4,4/6) (6,5/6) (10,5/6) = 37/6, over 10 px
    exact = pose_auc(errors, [10])[0]
    assert exact == pytest.approx(37 / 60)
    assert approximate_auc(errors, [10])[0] > exact


def _step_auc(errors, t, n_grid=200001):
    """Area under the step-function recall curve (fraction of errors <= e) up to t, numerically."""
    grid = np.linspace(0, t, n_grid)
    recall = (np.sort(np.asarray(errors, float))[None] <= grid[:, None]).mean(1)
    return np.trapezoid(recall, grid) / t


def test_exact_auc_is_the_piecewise_linear_recall_curve():
    """SuperGlue's exact AUC joins the recall points linearly: at most half a step (1 / 2n) above the
    step-function area, never below it."""
    rng = np.random.default_rng(0)
    errors = rng.exponential(4.0, 200)
    exact, step = pose_auc(errors, [10.0])[0], _step_auc(errors, 10.0)
    assert step - 1e-4 <= exact <= step + 1 / (2 * len(errors)) + 1e-4


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 40, allow_nan=False), min_size=1, max_size=30))
def test_approximate_auc_bounds(errors):
    """Bins read at their right edge over-estimate the step-function area, which is within 1/2n of the exact AUC."""
    for t in (5, 10, 20):
        exact, approx = pose_auc(errors, [t])[0], approximate_auc(errors, [t])[0]
        assert 0.0 <= exact <= 1.0 and 0.0 <= approx <= 1.0
        assert approx >= exact - 1 / (2 * len(errors)) - 1e-9


def test_mma_of_constructed_matches():
    H = np.array([[1, 0, 10], [0, 1, 0], [0, 0, 1]], float)  # shift by 10 px in x
    kpts0 = np.array([[0, 0], [50, 0], [0, 50], [50, 50], [100, 100]], float)
    offsets = np.array([0.0, 0.5, 2.0, 4.0, 20.0])
    kpts1 = kpts0 + [10, 0] + np.stack([offsets, np.zeros(5)], 1)
    e = reprojection_errors(kpts0, kpts1, np.arange(5), H)
    assert e == pytest.approx(offsets)
    empty = reprojection_errors(kpts0, kpts1, np.full(5, -1), H)
    assert len(empty) == 0
    # pair 1: 2/5, 3/5, 4/5, 4/5 within 1, 3, 5, 10 px; pair 2 has no match and scores 0
    assert mean_matching_accuracy([e, empty], [1, 3, 5, 10]) == pytest.approx([0.2, 0.3, 0.4, 0.4])
    assert mean_matching_accuracy([e], [4]) == pytest.approx([0.8])  # <= t (D2-Net)


def test_reprojection_error_is_one_way():
    H = np.diag([2.0, 2.0, 1.0])
    e = reprojection_errors(np.array([[10.0, 10.0]]), np.array([[21.0, 20.0]]), np.array([0]), H)
    assert e == pytest.approx([1.0])  # |H p0 - p1|, not the 0.5 px of the other direction


def test_symmetric_match_error_is_the_larger_direction():
    H = np.diag([2.0, 2.0, 1.0])  # zoom 2x: an error of 1 px in image 1 is 0.5 px in image 0
    kpts0 = np.array([[10.0, 10.0], [30.0, 30.0], [50.0, 50.0]])
    kpts1 = np.array([[21.0, 20.0], [60.0, 66.0], [0.0, 0.0]])
    m0 = np.array([0, -1, 1])  # keypoint 1 unmatched; keypoint 2 matched to kpts1[1]
    e = symmetric_match_errors(kpts0, kpts1, m0, H)
    assert e == pytest.approx([1.0, np.hypot(40.0, 34.0)])  # in matches0's order, the larger of the two directions
    assert homography_match_correctness(kpts0, kpts1, m0, H, threshold=1.5).tolist() == [True, False]
    assert len(symmetric_match_errors(kpts0, kpts1, np.full(3, -1), H)) == 0


def test_precision_recall_leave_out_ignored_keypoints():
    H = np.eye(3)
    kpts0 = np.array([[0, 0], [10, 0], [20, 0], [30, 0]], float)
    kpts1 = np.array([[0, 0], [10, 0], [21, 0], [100, 100]], float)
    gt0 = np.array([0, 1, -2, -1])
    m0 = np.array([0, 2, 2, 3])  # right; wrong (11 px); at an ignored keypoint; wrong (unmatched point)
    c = homography_match_counts(kpts0, kpts1, m0, gt0, H)
    assert c == {"n_pred": 3, "n_correct": 1, "n_gt": 2, "n_found": 1}
    s = summarize([c])
    assert s["precision"] == pytest.approx(100 / 3)
    assert s["recall"] == pytest.approx(50.0)
    assert s["f1"] == pytest.approx(100 * f1_score(1 / 3, 1 / 2)) and s["f1"] == pytest.approx(40.0)
    # the training loop's quick counts keep every prediction (the ignored one counts as correct)
    assert pair_match_counts(kpts0, kpts1, m0, gt0, H) == {"n_pred": 4, "n_correct": 2, "n_gt": 2}


def test_recall_counts_gt_matches_found_once():
    H = np.eye(3)
    kpts0 = np.array([[0, 0], [0.5, 0]], float)  # two keypoints on the same spot (SIFT orientations)
    kpts1 = np.array([[0, 0]], float)
    c = homography_match_counts(kpts0, kpts1, np.array([0, 0]), np.array([0, -2]), H)
    assert c["n_found"] == 1 and c["n_gt"] == 1
    assert summarize([c])["recall"] == pytest.approx(100.0)


def test_ransac_recovers_homography_and_corner_error():
    rng = np.random.default_rng(1)
    H = np.array([[0.9, 0.1, 20], [-0.05, 1.1, 5], [1e-4, 2e-4, 1]])
    kpts0 = rng.uniform(0, [640, 480], (60, 2))
    proj = np.c_[kpts0, np.ones(60)] @ H.T
    kpts1 = proj[:, :2] / proj[:, 2:]
    m0 = np.arange(60)
    m0[:10] = rng.permutation(np.arange(10, 60))[:10]  # 10 outliers
    H_est, inliers = estimate_homography(kpts0, kpts1, m0)
    assert homography_corner_error(H_est, H, 640, 480) < 1e-3
    assert inliers.sum() >= 50
    assert homography_corner_error(None, H, 640, 480) == np.inf
    assert estimate_homography(kpts0, kpts1, np.full(60, -1))[0] is None
