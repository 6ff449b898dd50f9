"""`samcli eval depth-pairs`: pose and GT-match scores of a matcher on a depth pair file's stored features."""
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from sam.data.megadepth import MegaDepthDataset, prepare_megadepth, write_depth_pairs
from sam.data.pairs import PairDataset
from sam.data.synthetic_scene import make_scene
from sam.eval.baselines import EvalMatcher
from sam.eval.depth_pairs import evaluate_depth_pairs
from samcli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def depth_pairs(tmp_path_factory):
    out = tmp_path_factory.mktemp("depth")
    make_scene(out, views=6, seed=3, size=(480, 360))
    prepare_megadepth(out, out / "index.npz", pairs_per_scene=20, overlap_range=(0.2, 0.9))
    write_depth_pairs(MegaDepthDataset(out / "index.npz", long_side=480, num_keypoints=512), out / "depth.h5")
    return out / "depth.h5"


def _oracle(path):
    ds = PairDataset(path)
    order = iter(range(len(ds)))

    def match(data):
        m = torch.stack([ds[next(order)]["gt_matches0"].clamp(min=-1) for _ in range(data["image0"]["keypoints"].shape[0])])
        return {"matches0": m, "matching_scores0": (m >= 0).float()}
    return EvalMatcher("oracle", match)


def test_ground_truth_matches_give_exact_poses_and_full_scores(depth_pairs):
    r = evaluate_depth_pairs(depth_pairs, _oracle(depth_pairs), batch_size=3)
    s = r["summary"]
    assert s["pairs"] == len(PairDataset(depth_pairs)) >= 3 and r["kind"] == "depth-pairs"
    assert s["gt_precision"] == pytest.approx(100.0) and s["gt_recall"] == pytest.approx(100.0)
    # GT matches are within 3 px and the scenes are a few planes, so poses are good but not exact
    assert s["auc"]["20"] > 50 and s["failed_estimates"] == 0
    oracle_auc = s["auc"]["20"]

    def shifted(data):
        B, M = data["image0"]["keypoints"].shape[:2]
        return {"matches0": torch.roll(torch.arange(M), 11)[None].repeat(B, 1), "matching_scores0": torch.ones(B, M)}

    s = evaluate_depth_pairs(depth_pairs, EvalMatcher("shifted", shifted))["summary"]
    assert s["gt_precision"] < 5 and s["auc"]["20"] < oracle_auc / 3


def test_cli_scores_stored_predictions_again_without_the_matcher(depth_pairs, tmp_path):
    out = tmp_path / "nn.json"
    r = runner.invoke(app, ["eval", "depth-pairs", "--data", str(depth_pairs), "--matcher", "nn-mutual", "--out", str(out)])
    assert r.exit_code == 0, r.output
    first = json.loads(out.read_text())
    assert out.with_suffix(".matches.h5").is_file() and first["predictions_reused"] == 0
    r = runner.invoke(app, ["eval", "depth-pairs", "--data", str(depth_pairs), "--matcher", "nn-mutual", "--out",
                            str(tmp_path / "again.json"), "--predictions", str(out.with_suffix(".matches.h5")),
                            "--ransac-threshold", "2", "--compare", str(out)])
    assert r.exit_code == 0, r.output
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["predictions_reused"] == first["summary"]["pairs"]
    assert again["summary"]["gt_f1"] == pytest.approx(first["summary"]["gt_f1"])  # same matches, another RANSAC
    assert np.isfinite(again["summary"]["auc"]["10"])


def test_cli_refuses_a_homography_pair_file(photo_dir, tmp_path):
    from sam.data.prepare import prepare_homography

    prepare_homography([photo_dir], tmp_path / "h.h5", 2, num_keypoints=64)
    r = runner.invoke(app, ["eval", "depth-pairs", "--data", str(tmp_path / "h.h5"), "--matcher", "nn", "--out",
                            str(tmp_path / "r.json")])
    assert r.exit_code != 0 and "no depth ground truth" in r.output and "Traceback" not in r.output
