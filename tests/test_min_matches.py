"""tools/min_matches.py: θ with a floor on the match count, on stored matches and their scores."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from min_matches import keep_at_least  # noqa: E402


def test_floor_on_the_match_count():
    rng = np.random.default_rng(0)
    matches0 = np.where(rng.random(200) < 0.7, rng.permutation(200), -1)
    scores0 = np.where(matches0 >= 0, rng.random(200), 0.0)
    above = np.where(scores0 > 0.5, matches0, -1)
    np.testing.assert_array_equal(keep_at_least(matches0, scores0, 0.5, 0, 0.1), above)   # no floor: plain θ
    n_above = int((above >= 0).sum())
    np.testing.assert_array_equal(keep_at_least(matches0, scores0, 0.5, n_above, 0.1), above)  # enough: unchanged
    kept = keep_at_least(matches0, scores0, 0.5, n_above + 20, 0.1)
    assert (kept >= 0).sum() == n_above + 20
    assert set(np.nonzero(above >= 0)[0]) <= set(np.nonzero(kept >= 0)[0])       # a superset of θ's matches
    assert scores0[kept >= 0].min() >= np.sort(scores0[(matches0 >= 0) & (scores0 > 0.1)])[::-1][n_above + 19]
    np.testing.assert_array_equal(kept[kept >= 0], matches0[kept >= 0])          # the stored partners
    few = keep_at_least(matches0, scores0, 0.5, 10_000, 0.1)                     # not enough above the floor
    np.testing.assert_array_equal(few, np.where(scores0 > 0.1, matches0, -1))
