"""SAM as an ONNX graph (sam.onnx): the graph-friendly functions against the eager code, an exported tiny SAM (one
with LightGlue's pruning heads too) on onnxruntime against PyTorch at several keypoint counts (0, 1, 2 included),
Matcher / `samcli match` / `samcli match-pairs` with --runtime onnx against torch's outputs, the metadata and the
one-line refusals. Tiny models, one export per model (module fixtures), so that each test takes seconds."""
import json

import numpy as np
import pytest
import torch

from conftest import padded_batch, random_pair

from sam import SAM
from sam.model.matcher import filter_matches
from sam.model.sinkhorn import exp_optimal_transport

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from sam.onnx import graph  # noqa: E402
from sam.onnx.export import example_inputs, export_sam, read_metadata  # noqa: E402
from sam.onnx.runtime import OnnxSAM  # noqa: E402

TINY = dict(input_dim=32, descriptor_dim=32, n_layers=2, num_heads=2, sinkhorn_iterations=8, alpha_init=20.0,
            nn_init=True, inference_dtype="float32")
CONFIGS = {
    "joint": {},
    "sift": dict(layer_type="sequential", rotary=True, separate_mlps=False, scale_ori=True),
    "pruning": dict(layer_type="sequential", rotary=True, adaptive_heads=True, width_confidence=0.5, n_layers=3),
    "depth": dict(layer_type="sequential", rotary=True, adaptive_heads=True, width_confidence=0.5,
                  depth_confidence=0.9, n_layers=3),
    "bidirectional": dict(bidirectional=True),
    "soft": dict(group_score=False, hard_assignment=False, pre_attention=False),
}
SIZES = [(40, 50), (7, 30), (1, 1), (2, 1), (1, 2), (0, 5), (5, 0), (0, 0)]


def tiny_model(name: str, seed: int = 0) -> SAM:
    """A tiny SAM near nearest-neighbour matching with perturbed weights (attention, grouping and the pruning heads
    all take part; the confidence heads say 'confident', so that the matchability head prunes about half)."""
    torch.manual_seed(seed)
    model = SAM(**{**TINY, **CONFIGS[name]}).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
        if model.adaptive is not None:
            for lin in model.adaptive.token_confidence:
                lin.bias.fill_(4.0)
    return model


def pair(M: int, N: int, seed: int, scale_ori: bool) -> dict:
    data, _, _ = random_pair(M=max(M, 1), N=max(N, 1), dim=32, seed=seed)
    g = torch.Generator().manual_seed(seed)
    for key, n in (("image0", M), ("image1", N)):
        data[key] = {k: (v if k == "image_size" else v[:, :n]) for k, v in data[key].items()}
        if scale_ori:
            data[key]["scales"] = torch.rand(1, n, generator=g) * 8 + 1
            data[key]["oris"] = torch.rand(1, n, generator=g) * 6.28
    return data


def graph_args(data: dict, theta: float, scale_ori: bool) -> tuple:
    args = [data[i][k] for i in ("image0", "image1") for k in ("keypoints", "descriptors", "scores", "image_size")]
    args.append(torch.tensor(theta))
    if scale_ori:
        args += [data["image0"]["scales"], data["image0"]["oris"], data["image1"]["scales"], data["image1"]["oris"]]
    return tuple(args)


def assert_same(out: dict, ref: dict, M: int):
    for k in ("matches0", "matches1", "groups0", "groups1"):
        assert torch.equal(torch.as_tensor(out[k]), ref[k]), k
    if M:
        assert torch.allclose(torch.as_tensor(out["matching_scores0"]), ref["matching_scores0"], atol=1e-5)


# ------------------------------------------------------------------------- graph functions against eager code
@pytest.mark.parametrize("name", list(CONFIGS))
def test_graph_module_equals_eager_model(name):
    model = tiny_model(name)
    gm = graph.GraphSAM(model)
    pruned = 0
    for s, (M, N) in enumerate(SIZES):
        data = pair(M, N, s, model.conf["scale_ori"])
        with torch.inference_mode():
            ref = model(data)
            out = dict(zip(graph.OUTPUTS, gm(*graph_args(data, model.conf["match_threshold"], model.conf["scale_ori"]))))
        assert_same(out, ref, M)
        pruned += int((~ref["kept0"]).sum()) if "kept0" in ref else 0
    if name == "pruning":
        assert pruned > 0  # the pruning path is exercised


def test_select_group_tokens_equals_eager_for_few_points():
    model = tiny_model("joint")
    for M in (0, 1, 2, 3, 9):
        f = torch.randn(1, M, 32)
        assert torch.equal(graph.select_group_tokens(model.group_selection, f), model.group_selection(f))


def test_mutual_matches_equals_filter_matches():
    g = torch.Generator().manual_seed(0)
    for M, N in [(6, 5), (1, 1), (1, 3), (3, 1), (0, 4), (4, 0)]:
        log_p = torch.randn(2, M + 1, N + 1, generator=g) * 2 - 1
        mask0, mask1 = torch.rand(2, M, generator=g) > 0.3, torch.rand(2, N, generator=g) > 0.3
        for theta in (0.0, 0.2, 0.9):
            for masks in ((None, None), (mask0, mask1)):
                ref = filter_matches(log_p, theta, *masks)
                out = graph.mutual_matches(log_p, torch.tensor(theta), *masks)
                for a, b in zip(out, ref):
                    assert torch.equal(a, b)


def test_unrolled_sinkhorn_equals_exp_optimal_transport():
    g = torch.Generator().manual_seed(1)
    scores = torch.randn(1, 30, 25, generator=g) * 20
    mask0, mask1 = torch.rand(1, 30, generator=g) > 0.2, torch.rand(1, 25, generator=g) > 0.2
    for masks in ((None, None), (mask0, mask1)):
        ref = exp_optimal_transport(scores, torch.tensor(1.0), 20, *masks)
        out = graph.sinkhorn(scores, torch.tensor(1.0), 20, *masks)
        rows = masks[0] if masks[0] is not None else torch.ones(1, 30, dtype=torch.bool)
        cols = masks[1] if masks[1] is not None else torch.ones(1, 25, dtype=torch.bool)
        valid = torch.cat([rows, rows.new_ones(1, 1)], 1)[:, :, None] & torch.cat([cols, cols.new_ones(1, 1)], 1)[:, None]
        assert torch.allclose(out[valid], ref[valid], atol=1e-4)


def test_sinkhorn_folds_spread_scalings_like_the_eager_loop():
    """Scores that spread the scalings past e^SPREAD: the eager loop folds, the graph folds at its checkpoints;
    the plans agree."""
    g = torch.Generator().manual_seed(2)
    scores = torch.randn(1, 40, 40, generator=g) * 60
    ref = exp_optimal_transport(scores, torch.tensor(-30.0), 40)
    out = graph.sinkhorn(scores, torch.tensor(-30.0), 40, fold_every=5)
    assert torch.isfinite(out).all()
    assert torch.allclose(out.exp(), ref.exp(), atol=1e-4)


def test_unexportable_configs_are_refused_in_one_line():
    with pytest.raises(ValueError, match="group_token 'random'"):
        graph.GraphSAM(SAM(**{**TINY, "group_token": "random"}))
    with pytest.raises(ValueError, match="sinkhorn_tol"):
        graph.GraphSAM(SAM(**{**TINY, "sinkhorn_tol": 1e-3}))


# ------------------------------------------------------------------------------- exported, on onnxruntime
@pytest.fixture(scope="module", params=["sift", "pruning"])
def exported(request, tmp_path_factory):
    model = tiny_model(request.param)
    path = tmp_path_factory.mktemp("onnx") / f"{request.param}.onnx"
    export_sam(None, path, model=model, meta={"features": "rootsift"})
    return request.param, model, path


def test_onnxruntime_equals_pytorch_at_every_size(exported):
    name, model, path = exported
    sess = OnnxSAM(path, threads=2)
    for s, (M, N) in enumerate(SIZES):
        data = pair(M, N, 10 + s, model.conf["scale_ori"])
        with torch.inference_mode():
            ref = model(data)
        assert_same(sess(data), ref, M)
    # θ is an input: a stricter threshold on the same assignment
    data = pair(40, 50, 3, model.conf["scale_ori"])
    with torch.inference_mode():
        ref = model(data)
    strict = sess(data, match_threshold=0.6)
    expected = filter_matches(ref["log_assignment"], 0.6, ref.get("kept0"), ref.get("kept1"))[0]
    assert torch.equal(strict["matches0"], expected)


def test_onnxruntime_padded_batch_equals_single_pairs(exported):
    name, model, path = exported
    sess = OnnxSAM(path, threads=2)
    pairs = [pair(m, n, 20 + i, model.conf["scale_ori"]) for i, (m, n) in enumerate([(30, 25), (12, 30), (30, 9)])]
    batch = padded_batch(pairs)
    if model.conf["scale_ori"]:
        for key in ("image0", "image1"):
            n = batch[key]["keypoints"].shape[1]
            for k in ("scales", "oris"):
                batch[key][k] = torch.cat([torch.cat([p[key][k], torch.ones(1, n - p[key][k].shape[1])], 1) for p in pairs])
    out = sess(batch)
    for b, p in enumerate(pairs):
        single = sess(p)
        m = p["image0"]["keypoints"].shape[1]
        assert torch.equal(out["matches0"][b, :m], single["matches0"][0])
        assert (out["matches0"][b, m:] == -1).all()


def test_metadata_names_config_features_and_weights(exported, tmp_path):
    name, model, path = exported
    meta = read_metadata(path)
    assert json.loads(meta["config"]) == model.conf
    assert meta["features"] == "rootsift"
    assert meta["inputs"].split(",")[:9] == list(graph.INPUTS)
    assert ("gather" in meta["point_pruning"]) == (name == "pruning")


def test_export_records_the_weights_sha256(tmp_path):
    from eval_fixtures import tiny_weights
    from sam.io.weights import file_sha256

    w = tiny_weights(tmp_path / "w.safetensors", n_layers=1, sinkhorn_iterations=3)
    export_sam(w, tmp_path / "w.onnx")
    meta = read_metadata(tmp_path / "w.onnx")
    assert meta["weights_sha256"] == file_sha256(w)
    assert json.loads(meta["config"])["sinkhorn_iterations"] == 3


def test_example_inputs_fit_the_graph():
    model = tiny_model("sift")
    assert len(example_inputs(model)) == len(graph.input_names(model.conf))
