"""HPatches evaluation (D2-Net protocol) on a small tree built from graf1/graf3 and synthetic changes."""
import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from eval_fixtures import build_hpatches_tree, tiny_weights
from sam.eval.baselines import build_matcher
from sam.eval.hpatches import evaluate_hpatches, list_sequences, read_homography
from sam.features import build_extractor
from samcli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return build_hpatches_tree(tmp_path_factory.mktemp("hpatches") / "hpatches-sequences-release")


@pytest.fixture(scope="module")
def nn_ratio_report(tree):
    return evaluate_hpatches(tree, build_matcher("nn-ratio"), build_extractor("rootsift", 256))


def test_layout_and_homographies(tree):
    assert [p.name for p in list_sequences(tree)] == ["i_graf", "v_graf"]
    assert np.allclose(read_homography(tree / "i_graf" / "H_1_3"), np.eye(3))


def test_mma_on_real_and_synthetic_pairs(nn_ratio_report):
    s = nn_ratio_report["summary"]
    assert s["illumination"]["pairs"] == 5 and s["viewpoint"]["pairs"] == 5 and s["overall"]["pairs"] == 10
    for split in ("overall", "illumination", "viewpoint"):
        mma = [s[split]["mma"][str(t)] for t in range(1, 11)]
        assert mma == sorted(mma) and 0 <= mma[0] and mma[-1] <= 100
    # SIFT + mutual + ratio matches these pairs well (graf1 -> graf3 is a real 40-degree viewpoint change)
    assert s["illumination"]["mma"]["3"] > 90 and s["viewpoint"]["mma"]["5"] > 80
    assert s["overall"]["mma"]["5"] == pytest.approx((s["illumination"]["mma"]["5"] + s["viewpoint"]["mma"]["5"]) / 2)
    real = next(p for p in nn_ratio_report["per_pair"] if p["sequence"] == "v_graf" and p["image"] == 2)
    assert real["matches"] > 30 and real["corner_error"] < 5 and real["accuracy"]["5"] > 0.8
    assert s["overall"]["auc@5px"] >= s["overall"]["auc@3px"] >= s["overall"]["auc@1px"] > 0


def test_wrong_ground_truth_lowers_accuracy(tree, tmp_path, nn_ratio_report):
    """The protocol measures the given homographies: an identity H_1_2 for graf3 makes its matches wrong."""
    bad = tmp_path / "bad"
    shutil.copytree(tree, bad)
    np.savetxt(bad / "v_graf" / "H_1_2", np.eye(3))
    r = evaluate_hpatches(bad, build_matcher("nn-ratio"), build_extractor("rootsift", 256))
    pair = lambda rep: next(p for p in rep["per_pair"] if p["sequence"] == "v_graf" and p["image"] == 2)  # noqa: E731
    assert pair(r)["accuracy"]["10"] < 0.3 < pair(nn_ratio_report)["accuracy"]["10"] - 0.5
    assert r["summary"]["viewpoint"]["mma"]["10"] < nn_ratio_report["summary"]["viewpoint"]["mma"]["10"] - 10
    assert r["summary"]["illumination"] == nn_ratio_report["summary"]["illumination"]


def test_stored_predictions_score_as_the_in_loop_evaluation(tree, tmp_path, nn_ratio_report):
    """predict -> h5 -> score: the same report as before, and a second run scores the file without matching."""
    calls = []
    nn = build_matcher("nn-ratio")
    counting = type(nn)(nn.name, lambda data: calls.append(1) or nn(data), nn.input_dim, nn.features, nn.info)
    stored = tmp_path / "hp.h5"
    first = evaluate_hpatches(tree, counting, build_extractor("rootsift", 256), predictions=stored)
    assert len(calls) == 10 and stored.is_file() and not first["predictions_reused"]
    assert first["summary"] == nn_ratio_report["summary"]
    again = evaluate_hpatches(tree, counting, build_extractor("rootsift", 256), predictions=stored, ransac_threshold=1.0)
    assert len(calls) == 10 and again["predictions_reused"]  # no matcher ran
    assert again["summary"]["overall"]["mma"] == first["summary"]["overall"]["mma"]  # same matches, another RANSAC
    with pytest.raises(ValueError, match="another run"):  # other keypoints: never scored as these
        evaluate_hpatches(tree, counting, build_extractor("rootsift", 128), predictions=stored)


def test_cli_hpatches_with_tiny_model(tree, tmp_path, nn_ratio_report):
    from sam.eval.report import save_report

    w = tiny_weights(tmp_path / "tiny.safetensors", nn_init=True)
    earlier = save_report(nn_ratio_report, tmp_path / "nn.json")
    out, plot = tmp_path / "sam.json", tmp_path / "mma.png"
    r = runner.invoke(app, ["eval", "hpatches", "--root", str(tree), "--matcher", "sam", "--weights", str(w),
                            "--max-keypoints", "128", "--match-threshold", "0", "--out", str(out), "--plot", str(plot),
                            "--compare", str(earlier)])
    assert r.exit_code == 0, r.output
    rep = json.loads(out.read_text())
    assert rep["matcher"] == "sam" and rep["features"] == "rootsift" and rep["max_keypoints"] == 128
    assert len(rep["per_pair"]) == 10 and all(p["keypoints0"] <= 128 for p in rep["per_pair"])
    assert set(rep["summary"]) == {"overall", "illumination", "viewpoint"}
    assert rep["summary"]["overall"]["matches_per_pair"] > 0
    # the earlier baseline report and this one, in the table and the plot
    assert "sam (tiny)" in r.stdout and "nn-ratio" in r.stdout
    assert "illum" in r.stdout and "view" in r.stdout and "1 illumination + 1 viewpoint" in r.stdout
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = runner.invoke(app, ["eval", "hpatches", "--root", str(tree), "--matcher", "nn", "--out", str(out), "--plot", "x.jpg"])
    assert r.exit_code == 1 and "--plot must end in .png" in r.stderr
    r = runner.invoke(app, ["eval", "hpatches", "--root", str(tree), "--matcher", "nn", "--out", str(out), "--compare", str(w)])
    assert r.exit_code == 1 and "not a JSON report" in r.stderr


def test_cli_hpatches_errors(tree, tmp_path):
    r = runner.invoke(app, ["eval", "hpatches", "--root", str(tmp_path / "nope"), "--matcher", "nn", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 1 and "HPatches root not found" in r.stderr
    broken = tmp_path / "broken"
    shutil.copytree(tree, broken)
    (broken / "i_graf" / "H_1_4").unlink()
    r = runner.invoke(app, ["eval", "hpatches", "--root", str(broken), "--matcher", "nn", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 1 and "i_graf has no H_1_4" in r.stderr and "Traceback" not in r.output
    (broken / "i_graf" / "H_1_4").write_text("1 2 3\n")
    r = runner.invoke(app, ["eval", "hpatches", "--root", str(broken), "--matcher", "nn", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 1 and "not an invertible 3x3 homography" in r.stderr
    assert not (tmp_path / "r.json").exists()
