"""tools/keypoint_counts.py: real keypoints and GT matches as the metrics count them, a report's pairs by GT count."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from eval_fixtures import make_pairs
from sam.data.pairs import PairDataset, ignore_padding
from sam.eval.metrics import summarize

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import keypoint_counts  # noqa: E402


def test_counts_are_those_the_metrics_see(tmp_path):
    # 2,000 keypoints per image: more than SIFT finds in most 640 x 480 crops, so images are padded
    path = make_pairs(tmp_path, "pairs.h5", [0, 1], 4, 2000)
    c = keypoint_counts.file_counts(path)
    ds = PairDataset(path)
    real, gt = [], []
    for i in range(len(ds)):
        it = ds[i]
        real += [int((it["scores0"] > 0).sum()), int((it["scores1"] > 0).sum())]
        gt.append(int((ignore_padding(it["gt_matches0"][None], it["scores0"][None], it["scores1"][None]) >= 0).sum()))
    assert c["pairs"] == 4
    assert min(real) < 2000  # padding is there and left out
    assert np.isclose(c["keypoints_mean"], np.mean(real)) and np.isclose(c["gt_mean"], np.mean(gt))
    assert np.isclose(c["pairs_below_10_gt"], np.mean(np.array(gt) < 10))


def test_report_bins_average_to_the_summary(tmp_path):
    rng = np.random.default_rng(0)
    per_pair = []
    for i in range(80):
        gt = int(rng.integers(0, 150))
        pred = int(rng.integers(0, 150))
        correct = min(pred, int(rng.integers(0, gt + 1)))
        per_pair.append({"n_pred": pred, "n_correct": correct, "n_gt": gt, "n_found": correct, "pair": f"{i:07d}"})
    rows = keypoint_counts.report_bins({"per_pair": per_pair})
    assert sum(r["pairs"] for r in rows) == len(per_pair)
    s = summarize(per_pair)
    for name in ("precision", "recall"):  # bin means weighted by their pair counts: the summary's mean over pairs
        assert np.isclose(sum(r[name] * r["pairs"] for r in rows) / len(per_pair), s[name])
    report = tmp_path / "r.json"
    report.write_text(json.dumps({"per_pair": per_pair}))
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "keypoint_counts.py"), "--report", str(report)],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.strip().splitlines()) == 1 + len(rows)


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "bad.json").write_text("not json")
    (tmp_path / "notpairs.h5").write_bytes(b"not h5")
    tool = [sys.executable, str(ROOT / "tools" / "keypoint_counts.py")]
    for args in ([str(tmp_path / "missing.h5")], [str(tmp_path / "notpairs.h5")], ["--report", str(tmp_path / "bad.json")],
                 ["--report", str(tmp_path / "missing.json")]):
        r = subprocess.run([*tool, *args], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr
