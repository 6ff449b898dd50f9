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


def test_example_inputs_fit_the_graph():
    model = tiny_model("sift")
    assert len(example_inputs(model)) == len(graph.input_names(model.conf))


# ----------------------------------------------------------------------- Matcher and the CLI, --runtime onnx
@pytest.fixture(scope="module")
def onnx_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("onnx_cache")
    mp.setenv("SAM_ONNX_CACHE", str(path))
    yield path
    mp.undo()


@pytest.fixture(scope="module")
def tiny_rootsift(tmp_path_factory, onnx_cache):
    """A tiny RootSIFT SAM near NN matching, two small images (graf1, turned), and its export made once into the cache."""
    import cv2
    from eval_fixtures import ASSETS, tiny_weights

    from sam.onnx.runtime import cached_model

    root = tmp_path_factory.mktemp("tiny_rootsift")
    w = tiny_weights(root / "tiny.safetensors", nn_init=True, alpha_init=400.0, noise=0.01, sinkhorn_iterations=5)
    img = cv2.resize(cv2.imread(str(ASSETS / "graf1.png"), cv2.IMREAD_GRAYSCALE), (320, 256), interpolation=cv2.INTER_AREA)
    turned = cv2.warpAffine(img, cv2.getRotationMatrix2D((160, 128), 4, 1.03), (320, 256), borderValue=128)
    images = [root / "a.png", root / "b.png"]  # graf1 and graf1 turned 4 degrees: the tiny model finds matches
    cv2.imwrite(str(images[0]), img)
    cv2.imwrite(str(images[1]), turned)
    cached_model(w)
    return w, images


def test_matcher_runtime_onnx_equals_torch_fp32(tiny_rootsift):
    from sam.matching import Matcher

    w, (p0, p1) = tiny_rootsift
    torch_m, onnx_m = Matcher(w, 300, dtype="float32"), Matcher(w, 300, runtime="onnx")
    a, b = torch_m.match(p0, p1), onnx_m.match(p0, p1)
    assert (a.matches0 >= 0).sum() > 20
    assert np.array_equal(a.matches0, b.matches0) and np.array_equal(a.groups0, b.groups0)
    assert np.array_equal(a.groups1, b.groups1) and np.allclose(a.matching_scores0, b.matching_scores0, atol=1e-5)
    f0, f1 = torch_m.extract(torch_m_image(p0)), torch_m.extract(torch_m_image(p1))
    strict_t, strict_o = torch_m.match_features(f0, f1, 0.6), onnx_m.match_features(f0, f1, 0.6)
    assert np.array_equal(strict_t["matches0"], strict_o["matches0"])


def torch_m_image(path):
    from sam.io.images import decode_image

    return decode_image(path)[0]


def test_runtime_settings_are_refused_in_one_line(tiny_rootsift):
    from sam.matching import Matcher

    w, _ = tiny_rootsift
    with pytest.raises(ValueError, match="runtime must be one of torch, onnx"):
        Matcher(w, 100, runtime="tensorrt")
    with pytest.raises(ValueError, match="runs float32"):
        Matcher(w, 100, runtime="onnx", dtype="bfloat16")
    with pytest.raises(ValueError, match="on the CPU"):
        Matcher(w, 100, runtime="onnx", device="cuda")
    with pytest.raises(ValueError, match="runs SAM only"):
        Matcher(None, 100, matcher="nn-mutual", features="rootsift", runtime="onnx")


def _cli(args):
    from typer.testing import CliRunner

    from samcli.main import app

    return CliRunner().invoke(app, [str(a) for a in args])


def test_cli_match_runtime_onnx_writes_torch_fp32s_file(tiny_rootsift, tmp_path):
    w, (p0, p1) = tiny_rootsift
    for runtime in ("torch", "onnx"):
        res = _cli(["match", p0, p1, "--weights", w, "--max-keypoints", 300, "--dtype", "float32", "--runtime", runtime,
                    "--save", tmp_path / f"{runtime}.npz"])
        assert res.exit_code == 0, res.output
    a, b = np.load(tmp_path / "torch.npz"), np.load(tmp_path / "onnx.npz")
    for k in ("keypoints0", "matches0", "matches", "groups0", "groups1"):
        assert np.array_equal(a[k], b[k]), k
    assert np.allclose(a["scores"], b["scores"], atol=1e-5)


def test_cli_match_pairs_runtime_onnx_writes_torch_fp32s_files(tiny_rootsift, tmp_path):
    import h5py

    w, (p0, p1) = tiny_rootsift
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{p0.name} {p1.name}\n{p1.name} {p0.name}\n{p0.name} {p0.name}\n")
    for runtime in ("torch", "onnx"):
        res = _cli(["match-pairs", pairs, "--image-dir", p0.parent, "--features", tmp_path / f"f_{runtime}.h5",
                    "--matches", tmp_path / f"m_{runtime}.h5", "--weights", w, "--max-keypoints", 300, "--dtype",
                    "float32", "--runtime", runtime])
        assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "m_torch.h5") as a, h5py.File(tmp_path / "m_onnx.h5") as b:
        names = []
        a.visit(lambda n: names.append(n) if isinstance(a[n], h5py.Dataset) else None)
        assert names
        for n in names:
            assert np.allclose(a[n][()], b[n][()], atol=1e-5), n
        assert dict(a.attrs) == dict(b.attrs)


def test_cli_bad_runtime_and_missing_onnxruntime_are_one_line(tiny_rootsift, monkeypatch):
    import importlib.util

    w, (p0, p1) = tiny_rootsift
    res = _cli(["match", p0, p1, "--weights", w, "--runtime", "tensorrt"])
    assert res.exit_code == 1 and "runtime must be one of torch, onnx" in res.output
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnxruntime" else real(name, *a))
    res = _cli(["match", p0, p1, "--weights", w, "--runtime", "onnx"])
    assert res.exit_code == 1 and "pip install 'sam-matcher[onnx]'" in res.output
    assert len([line for line in res.output.splitlines() if line.strip()]) == 1


def test_cli_export_onnx_writes_metadata_and_refuses_bad_paths(tiny_rootsift, tmp_path):
    from sam.io.weights import file_sha256

    w, _ = tiny_rootsift
    res = _cli(["export", "onnx", "--weights", w, "--out", tmp_path / "sam.txt"])
    assert res.exit_code == 1 and "--out must end in .onnx" in res.output
    res = _cli(["export", "onnx", "--weights", w, "--out", tmp_path / "sam.onnx", "--features-out", tmp_path / "f.onnx"])
    assert res.exit_code == 1 and "no ONNX graph" in res.output  # RootSIFT is OpenCV's
    res = _cli(["export", "onnx", "--weights", w, "--out", tmp_path / "sam.onnx"])
    assert res.exit_code == 0, res.output
    meta = read_metadata(tmp_path / "sam.onnx")
    assert meta["weights_sha256"] == file_sha256(w) and meta["features"] == "rootsift"
    assert json.loads(meta["config"])["sinkhorn_iterations"] == 5
