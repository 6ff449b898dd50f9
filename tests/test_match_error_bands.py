"""tools/match_error_bands.py: stored matches sorted into bands of symmetric reprojection error."""
import sys
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from sam.io import hloc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from match_error_bands import BANDS, error_bands  # noqa: E402


def test_bands_of_constructed_matches(tmp_path):
    H = np.array([[1, 0, 5], [0, 1, 0], [0, 0, 1]], float)  # shift by 5 px in x
    kpts0 = np.array([[10, 10], [40, 10], [70, 10], [100, 10], [130, 10], [160, 10]], np.float32)
    offsets = np.array([0.5, 2.5, 3.5, 4.5, 6.0, 20.0])       # one match per band but 1-2 px
    kpts1 = (kpts0 + [5, 0] + np.stack([offsets, np.zeros(6)], 1)).astype(np.float32)
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.05], np.float32)
    with h5py.File(tmp_path / "f.h5", "w") as f:
        for name, kp in (("a.png", kpts0), ("b.png", kpts1)):
            feats = SimpleNamespace(keypoints=kp, descriptors=np.zeros((6, 4)), scores=np.ones(6), image_size=(200, 50))
            hloc.write_group(f, name, hloc.features_to_datasets(feats))
    with h5py.File(tmp_path / "m.h5", "w") as f:
        hloc.write_group(f, hloc.pair_name("a.png", "b.png"), hloc.matches_to_datasets(np.arange(6), scores))
    pair_set = SimpleNamespace(pairs=[("a.png", "b.png")], homographies={("a.png", "b.png"): H})

    rows = error_bands(pair_set, tmp_path / "f.h5", tmp_path / "m.h5", theta=None)
    assert [r["band_px"] for r in rows] == ["0-1", "1-2", "2-3", "3-4", "4-5", "5-8", ">8"] and len(rows) == len(BANDS)
    assert [r["matches"] for r in rows] == [1, 0, 1, 1, 1, 1, 1]
    assert rows[0]["median_score"] == pytest.approx(0.9) and rows[3]["median_score"] == pytest.approx(0.7)
    # the ground truth of keypoint 0: a true partner within 3 px, 3-5 px away (ignored), or none within 5 px
    assert [rows[i]["positive"] for i in (0, 2)] == [100.0, 100.0]
    assert [rows[i]["ignored"] for i in (3, 4)] == [100.0, 100.0]
    assert [rows[i]["unmatched"] for i in (5, 6)] == [100.0, 100.0]
    above = error_bands(pair_set, tmp_path / "f.h5", tmp_path / "m.h5", theta=0.1)  # the 20 px match scores 0.05
    assert [r["matches"] for r in above] == [1, 0, 1, 1, 1, 1, 0]
    assert sum(r["share"] for r in above) == pytest.approx(100.0)
