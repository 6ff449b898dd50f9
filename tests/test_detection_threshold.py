"""The learned detectors' score threshold as a match-pairs setting: ALIKED's top-k mode keeps exactly
--max-keypoints, the threshold is recorded in features.h5, and files of another threshold are not mixed in."""
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from sam.features import build_extractor, detection_threshold_attr
from sam.io import hloc
from sam.match_pairs import match_pairs
from sam.matching import Matcher

ASSETS = Path(__file__).resolve().parents[1] / "assets"
K = 300


def test_threshold_attribute_names_the_default_as_default():
    assert detection_threshold_attr(build_extractor("aliked", K)) == "default"
    assert detection_threshold_attr(build_extractor("aliked", K, detection_threshold=0.2)) == "default"
    assert detection_threshold_attr(build_extractor("aliked", K, detection_threshold=0)) == "0"
    assert detection_threshold_attr(build_extractor("aliked", K, detection_threshold=0.05, as_matched=True)) == "0.05"
    assert detection_threshold_attr(build_extractor("rootsift", K)) == "default"


def test_sift_refuses_a_detection_threshold():
    with pytest.raises(ValueError, match="learned detectors"):
        build_extractor("rootsift", K, detection_threshold=0.1)


def test_provenance_defaults_apply_to_our_files_only(tmp_path):
    ours, foreign = tmp_path / "ours.h5", tmp_path / "foreign.h5"
    with h5py.File(ours, "w") as f:  # written before the attribute existed: at the extractor's default
        f.attrs["sam_extractor"] = "aliked"
    h5py.File(foreign, "w").close()  # hloc's own file: no attributes at all
    hloc.check_provenance(ours, {"sam_detection_threshold": "default"}, "features", foreign_ok=True)
    with pytest.raises(ValueError, match="detection_threshold=default; this run: detection_threshold=0"):
        hloc.check_provenance(ours, {"sam_detection_threshold": "0"}, "features", foreign_ok=True)
    hloc.check_provenance(foreign, {"sam_detection_threshold": "0"}, "features", foreign_ok=True)
    hloc.check_provenance(tmp_path / "new.h5", {"sam_detection_threshold": "0"}, "features")  # nothing there yet


def test_top_k_mode_keeps_max_keypoints_and_is_recorded(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    g1 = cv2.imread(str(ASSETS / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    flat = cv2.GaussianBlur(g1, (0, 0), 6)  # few peaks above ALIKED's 0.2 once blurred
    cv2.imwrite(str(images / "a.png"), g1)
    cv2.imwrite(str(images / "b.png"), flat)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("a.png b.png\n")

    def run(threshold, name):
        m = Matcher(matcher="nn-mutual", features="aliked", max_keypoints=K, detection_threshold=threshold)
        match_pairs(pairs, images, tmp_path / f"{name}.features.h5", tmp_path / f"{name}.matches.h5", m, resize=512)
        with h5py.File(tmp_path / f"{name}.features.h5", "r") as f:
            return {k: f[k]["keypoints"].shape[0] for k in ("a.png", "b.png")}, f.attrs["sam_detection_threshold"]

    counts, attr = run(0.0, "topk")
    assert attr == "0" and counts == {"a.png": K, "b.png": K}
    counts, attr = run(None, "reference")
    assert attr == "default" and counts["b.png"] < K
    with pytest.raises(ValueError, match="detection_threshold=0; this run: detection_threshold=default"):
        m = Matcher(matcher="nn-mutual", features="aliked", max_keypoints=K)
        match_pairs(pairs, images, tmp_path / "topk.features.h5", tmp_path / "other.matches.h5", m, resize=512)
    assert not (tmp_path / "other.matches.h5").exists()
