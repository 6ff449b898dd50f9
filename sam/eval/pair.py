"""One real image pair with a ground-truth homography (e.g. opencv's graf1 -> graf3 with H1to3p.xml):
correct matches and precision at 3 px, and the corner error of the RANSAC homography — for SAM and the
baselines on the same keypoints."""
from __future__ import annotations

from ..geometry import homography_corner_error
from .homography import estimate_homography
from .hpatches import extract, match_features, read_homography
from .metrics import homography_match_correctness


def evaluate_image_pair(image0, image1, homography, matcher, extractor, resize=None, threshold=3.0,
                        ransac_threshold=3.0, ransac: str = "ransac") -> dict:
    """-> keypoints, matches, correct, precision (%), corner_error (px) of the homography that `ransac` (a
    sam.robust preset: "ransac" the paper's protocol, "magsac++" what `samcli match` users get) estimates."""
    H = read_homography(homography)
    f0, f1 = extract(extractor, image0, resize), extract(extractor, image1, resize)
    matches0 = match_features(matcher, f0, f1)
    correct = homography_match_correctness(f0.keypoints, f1.keypoints, matches0, H, threshold)
    H_est, _ = estimate_homography(f0.keypoints, f1.keypoints, matches0, ransac, ransac_threshold)
    n = int((matches0 >= 0).sum())
    return {"matcher": matcher.name, "keypoints": [len(f0), len(f1)], "matches": n, "correct": int(correct.sum()),
            "precision": 100.0 * float(correct.mean()) if n else 0.0,
            "corner_error": homography_corner_error(H_est, H, *f0.image_size), "threshold_px": threshold}
