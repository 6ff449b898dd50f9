"""Baseline matchers, the homography evaluation (Table 1) and `samcli eval homography`."""
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from eval_fixtures import make_pairs, tiny_weights
from sam.eval.baselines import EvalMatcher, build_matcher, nearest_neighbour_match
from sam.eval.homography import evaluate_homography
from samcli.main import app

runner = CliRunner()


def _unit(*rows):
    d = np.array(rows, dtype=np.float32)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# image 0: a unique point, an ambiguous one (two near-identical candidates), one whose nearest
# neighbour prefers another point, and a unique one.
DESC0 = _unit([1, 0, 0, 0], [0, 1, 0, 0], [0.8, 0, 0, 0.6], [0, 0, 1, 0])
DESC1 = _unit([1, 0, 0, 0], [0, 1, 0.3, 0], [0, 1, -0.32, 0], [0, 0, 1, 0])  # d(1,1) / d(1,2) = 0.94


def test_nearest_neighbour_variants_on_constructed_case():
    m_nn, s_nn = nearest_neighbour_match(DESC0, DESC1)
    m_mutual, _ = nearest_neighbour_match(DESC0, DESC1, mutual=True)
    m_ratio, s_ratio = nearest_neighbour_match(DESC0, DESC1, mutual=True, ratio=0.8)
    assert isinstance(m_nn, np.ndarray) and m_nn.dtype == np.int64
    assert m_nn.tolist() == [0, 1, 0, 3]           # many-to-one allowed
    assert m_mutual.tolist() == [0, 1, -1, 3]      # point 2 is not point 0's mutual neighbour
    assert m_ratio.tolist() == [0, -1, -1, 3]      # the ambiguous point fails Lowe's ratio test
    assert s_nn[0] == pytest.approx(1.0) and s_nn[2] == pytest.approx(0.8)
    assert s_ratio[1] == 0.0


def test_nearest_neighbour_batched_with_masks():
    d0, d1 = torch.from_numpy(DESC0)[None].repeat(2, 1, 1), torch.from_numpy(DESC1)[None].repeat(2, 1, 1)
    mask1 = torch.ones(2, 4, dtype=torch.bool)
    mask1[1, 2] = False  # hide one of the two ambiguous candidates in the second pair
    m, _ = nearest_neighbour_match(d0, d1, mutual=True, ratio=0.8, mask1=mask1)
    assert isinstance(m, torch.Tensor)
    assert m[0].tolist() == [0, -1, -1, 3]
    assert m[1].tolist() == [0, 1, -1, 3]  # no longer ambiguous
    one, _ = nearest_neighbour_match(DESC0[:1], DESC1[:1], ratio=0.8)  # a single candidate passes
    assert one.tolist() == [0]


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    return make_pairs(tmp_path_factory.mktemp("homog"), "val.h5", seeds=[11], num_pairs=6, num_keypoints=128)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    d = tmp_path_factory.mktemp("weights")
    # nn_init: the untrained model is a soft mutual NN, so with θ = 0 it returns real matches
    return (tiny_weights(d / "sam.safetensors", nn_init=True),
            tiny_weights(d / "nogroup.safetensors", nn_init=True, group_score=False))


def test_oracle_and_shuffled_matchers(pairs):
    """The metric pipeline itself: GT matches score 100 % and a near-perfect homography; shifted ones score 0."""
    from sam.data.pairs import PairDataset

    ds = PairDataset(pairs)
    gt = {k: ds[i]["gt_matches0"] for i, k in enumerate(ds.keys)}
    order = iter(ds.keys)

    def oracle(data):
        B = data["image0"]["keypoints"].shape[0]
        m = torch.stack([gt[next(order)].clamp(min=-1) for _ in range(B)])
        return {"matches0": m, "matching_scores0": (m >= 0).float()}

    r = evaluate_homography(pairs, EvalMatcher("oracle", oracle), batch_size=4)
    s = r["summary"]
    assert s["pairs"] == 6 and len(r["per_pair"]) == 6
    assert s["precision"] == pytest.approx(100.0) and s["recall"] == pytest.approx(100.0)
    assert s["auc@10px"] > 60 and s["auc@10px"] >= s["auc@5px"] >= s["auc@3px"] >= s["auc@1px"]

    def shifted(data):
        B, M = data["image0"]["keypoints"].shape[:2]
        return {"matches0": torch.roll(torch.arange(M), 7)[None].repeat(B, 1), "matching_scores0": torch.ones(B, M)}

    s = evaluate_homography(pairs, EvalMatcher("shifted", shifted))["summary"]
    assert s["precision"] < 5 and s["recall"] < 5


def test_baselines_rank_as_expected(pairs):
    s = {m: evaluate_homography(pairs, build_matcher(m))["summary"] for m in ("nn", "nn-mutual", "nn-ratio")}
    assert s["nn"]["precision"] < s["nn-mutual"]["precision"] < s["nn-ratio"]["precision"]
    assert s["nn"]["matches_per_pair"] > s["nn-mutual"]["matches_per_pair"] > s["nn-ratio"]["matches_per_pair"]


def test_sam_batching_does_not_change_results(pairs, weights):
    m = build_matcher("sam", weights[0], match_threshold=0.0)
    a = evaluate_homography(pairs, m, batch_size=4)
    b = evaluate_homography(pairs, m, batch_size=1)
    assert sum(p["n_pred"] for p in a["per_pair"]) > 0
    assert [p["n_pred"] for p in a["per_pair"]] == [p["n_pred"] for p in b["per_pair"]]
    assert [p["n_correct"] for p in a["per_pair"]] == [p["n_correct"] for p in b["per_pair"]]
    assert a["summary"]["f1"] == pytest.approx(b["summary"]["f1"]) and a["summary"]["f1"] > 20


def test_stored_predictions_score_as_the_in_loop_evaluation(pairs, weights, tmp_path):
    """Predictions -> matches.h5 -> scores gives exactly the numbers of matching and scoring in one loop (the
    evaluation before predictions were stored); re-scoring with another RANSAC threshold never reruns the
    matcher; a file of another matcher is refused."""
    from sam.data.pairs import PairDataset, collate, ignore_padding, to_model_input
    from sam.eval.homography import evaluate_pair, summarize

    sam = build_matcher("sam", weights[0], match_threshold=0.0)
    ds = PairDataset(pairs)
    in_loop = []
    for i, key in enumerate(ds.keys):
        batch = collate([ds[i]])
        m0 = sam(to_model_input(batch, True))["matches0"][0].numpy()
        gt0 = ignore_padding(batch["gt_matches0"], batch["scores0"], batch["scores1"])[0].numpy()
        in_loop.append(evaluate_pair(batch["keypoints0"][0].numpy(), batch["keypoints1"][0].numpy(), m0, gt0,
                                     batch["H_0to1"][0].numpy().astype(np.float64), (640, 480)))
    stored = tmp_path / "sam.matches.h5"
    report = evaluate_homography(pairs, sam, batch_size=1, predictions=stored)
    assert report["predictions"] == str(stored) and stored.is_file()
    assert [{k: v for k, v in r.items() if k != "pair"} for r in report["per_pair"]] == in_loop
    assert report["summary"] == {**summarize(in_loop), "match_ms_per_pair": report["summary"]["match_ms_per_pair"]}

    calls = []
    counting = EvalMatcher(sam.name, lambda d: calls.append(1) or sam(d), sam.input_dim, sam.features, sam.info)
    again = evaluate_homography(pairs, counting, predictions=stored, ransac_threshold=1.0)
    assert not calls and again["predictions_reused"] == len(ds) and any("stored predictions" in n for n in again["notices"])
    assert [r["n_correct"] for r in again["per_pair"]] == [r["n_correct"] for r in in_loop]
    with pytest.raises(ValueError, match="predictions of another run"):
        evaluate_homography(pairs, build_matcher("nn-mutual"), predictions=stored)


def test_cli_homography_report(pairs, weights, tmp_path):
    out = tmp_path / "nn.json"
    r = runner.invoke(app, ["eval", "homography", "--data", str(pairs), "--matcher", "nn-ratio", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "Homography estimation" in r.stdout and "nn-ratio" in r.stdout
    rep = json.loads(out.read_text())
    assert rep["matcher"] == "nn-ratio" and rep["summary"]["pairs"] == 6
    for key in ("auc@1px", "auc@3px", "auc@5px", "auc@10px", "precision", "recall", "f1"):
        assert 0 <= rep["summary"][key] <= 100
    assert all(set(p) >= {"n_pred", "n_correct", "n_gt", "n_found", "corner_error", "pair"} for p in rep["per_pair"])

    out2 = tmp_path / "sam.json"
    r = runner.invoke(app, ["eval", "homography", "--data", str(pairs), "--matcher", "sam", "--weights", str(weights[0]),
                            "--out", str(out2), "--compare", str(out), "--batch-size", "3"])
    assert r.exit_code == 0, r.output
    assert "nn-ratio" in r.stdout and "sam (sam)" in r.stdout  # the compared row and this one
    assert json.loads(out2.read_text())["matcher_info"]["group_score"] is True

    r = runner.invoke(app, ["eval", "homography", "--data", str(pairs), "--matcher", "sam-nogroup", "--weights",
                            str(weights[1]), "--out", str(tmp_path / "ng.json")])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("args, message", [
    (["--matcher", "sam-nogroup"], "needs --weights"),
    (["--matcher", "bogus"], "unknown matcher"),
    (["--matcher", "nn", "--weights", "w.safetensors"], "takes no weights"),
    (["--matcher", "sam", "--weights", "missing.safetensors"], "weights not found"),
])
def test_cli_homography_errors(pairs, tmp_path, args, message):
    r = runner.invoke(app, ["eval", "homography", "--data", str(pairs), "--out", str(tmp_path / "r.json"), *args])
    assert r.exit_code == 1
    assert message in r.stderr and "Traceback" not in r.output
    assert not (tmp_path / "r.json").exists()


def test_cli_homography_rejects_full_model_as_nogroup_and_bad_data(pairs, weights, tmp_path):
    r = runner.invoke(app, ["eval", "homography", "--data", str(pairs), "--matcher", "sam-nogroup", "--weights",
                            str(weights[0]), "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 1 and "group_score true" in r.stderr
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an h5 file")
    r = runner.invoke(app, ["eval", "homography", "--data", str(bad), "--matcher", "nn", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 1 and "not a readable h5" in r.stderr
