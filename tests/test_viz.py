"""The match picture: a readable subset of the most confident lines by default, every match with --draw-all,
while the statistics and the saved matches keep all of them."""
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from eval_fixtures import tiny_weights
from sam.defaults import DRAWN_MATCHES
from sam.viz import drawn_matches
from samcli.main import app

ROOT = Path(__file__).resolve().parents[1]


def test_the_most_confident_matches_are_drawn():
    scores = np.random.default_rng(0).random(500)
    rows = drawn_matches(scores, 150)
    assert len(rows) == 150 and len(set(rows)) == 150
    assert scores[rows].min() >= np.sort(scores)[-150]  # none left out is more confident than one drawn
    assert sorted(drawn_matches(scores, None)) == list(range(500))
    assert len(drawn_matches(scores[:20], 150)) == 20


def test_match_draws_a_subset_by_default_and_all_with_draw_all(tmp_path):
    """Same matches saved either way; the default picture differs from --draw-all's once there are more matches than
    are drawn (a tiny model at nearest-neighbour matching finds hundreds on graf)."""
    import cv2

    weights = tiny_weights(tmp_path / "w.safetensors", nn_init=True, alpha_init=1000)  # nearest-neighbour matching
    outs = {}
    for name, extra in (("subset", []), ("all", ["--draw-all"])):
        r = CliRunner().invoke(app, ["match", str(ROOT / "assets" / "graf1.png"), str(ROOT / "assets" / "graf3.png"),
                                     "--weights", str(weights), "--threshold", "0", "--max-keypoints", "512",
                                     "--no-groups", "--out", str(tmp_path / f"{name}.png"), "--save", str(tmp_path / f"{name}.npz"),
                                     *extra])
        assert r.exit_code == 0, r.output
        outs[name] = np.load(tmp_path / f"{name}.npz")["matches"], cv2.imread(str(tmp_path / f"{name}.png"))
    (m_subset, pic_subset), (m_all, pic_all) = outs["subset"], outs["all"]
    assert len(m_all) > DRAWN_MATCHES and np.array_equal(m_subset, m_all)
    assert pic_subset.shape == pic_all.shape and not np.array_equal(pic_subset, pic_all)
