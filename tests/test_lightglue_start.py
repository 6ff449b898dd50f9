"""`model.layer_type: sequential` (LightGlue's layer in SAM) and the LightGlue start (sam.model.lightglue_start):
the transplanted transformer gives pretrained LightGlue's similarity exactly, the sequential layer's fast path equals
its reference and treats the two images alike, nn_init makes it the identity, and `train.freeze` keeps what it names."""
import json

import pytest
import torch
from typer.testing import CliRunner

from test_fast_paths import assert_fast_equals_reference, structured_model

from sam import SAM
from sam.model.encoding import normalize_keypoints
from sam.model.lightglue_start import sam_from_lightglue, self_qkv_rows
from sam.model.score import point_scores

SMALL = {"input_dim": 32, "descriptor_dim": 32, "n_layers": 2, "num_heads": 4, "layer_type": "sequential",
         "separate_mlps": False, "rotary": True, "rotary_init_std": 3.0}


@pytest.fixture(scope="module")
def lightglue():
    from sam.peers import load_lightglue

    return load_lightglue("lightglue", adaptive=False)


def _random_image(B, M, dim, seed):
    g = torch.Generator().manual_seed(seed)
    return {"keypoints": torch.rand(B, M, 2, generator=g) * torch.tensor([640.0, 480.0]),
            "descriptors": torch.nn.functional.normalize(torch.randn(B, M, dim, generator=g), dim=-1),
            "image_size": torch.tensor([[640.0, 480.0]] * B)}


def test_self_qkv_rows_is_a_permutation_that_puts_q_k_v_in_blocks():
    rows = self_qkv_rows(heads=4, dim=32)
    assert sorted(rows.tolist()) == list(range(96))
    # LightGlue's row of (head h, channel c, q/k/v t) is h*24 + c*3 + t; SAM's Q block comes first, heads contiguous
    assert rows[:8].tolist() == [0, 3, 6, 9, 12, 15, 18, 21] and rows[8] == 24 and rows[32] == 1 and rows[64] == 2


@pytest.mark.parametrize("fast", [False, True])
def test_lightglue_start_reproduces_pretrained_lightglue_similarity(lightglue, fast):
    """SAM's transformer (no group tokens) on the transplanted weights gives LightGlue's last-layer similarity."""
    import kornia.feature.lightglue as klg

    sam = sam_from_lightglue(lightglue, dustbin=5.0).eval()
    a, b = _random_image(1, 200, 128, 0), _random_image(1, 170, 128, 1)
    with torch.inference_mode():
        x0, x1 = lightglue.input_proj(a["descriptors"]), lightglue.input_proj(b["descriptors"])
        e0 = lightglue.posenc(klg.normalize_keypoints(a["keypoints"], a["image_size"]))
        e1 = lightglue.posenc(klg.normalize_keypoints(b["keypoints"], b["image_size"]))
        for layer in lightglue.transformers:
            x0, x1 = layer(x0, x1, e0, e1)
        _, sim = lightglue.log_assignment[-1](x0, x1)
        n0, n1 = (normalize_keypoints(i["keypoints"], i["image_size"], 0.7) for i in (a, b))
        f0 = sam.posenc(sam.input_proj(a["descriptors"]), n0, torch.ones(1, 200))
        f1 = sam.posenc(sam.input_proj(b["descriptors"]), n1, torch.ones(1, 170))
        r0, r1 = sam.rotary(n0, 0), sam.rotary(n1, 0)
        for layer in sam.layers:
            f0, f1 = layer(f0, f1, fast=fast, rope0=r0, rope1=r1)
        s = point_scores(sam.final_proj(f0), sam.final_proj(f1)) * sam.log_alpha.exp()
    assert sim.abs().max() > 10  # a trained model's similarities, not a degenerate start
    assert torch.allclose(s, sim, atol=1e-3), (s - sim).abs().max()
    assert float(sam.beta.detach()) == 0.0 and float(sam.dustbin.detach()) == 5.0


def test_lightglue_start_refuses_a_config_it_cannot_hold(lightglue):
    with pytest.raises(ValueError, match="layer_type sequential"):
        sam_from_lightglue(lightglue, dustbin=5.0, layer_type="joint")


def test_sequential_fast_path_equals_reference(pair_factory):
    assert_fast_equals_reference(structured_model(**SMALL), pair_factory, [(60, 54), (41, 50)])


def test_sequential_layer_treats_both_images_alike():
    torch.manual_seed(0)
    layer = structured_model(**SMALL).layers[0]
    x0, x1 = torch.randn(2, 30, 32), torch.randn(2, 25, 32)
    with torch.no_grad():
        y0, y1 = layer(x0, x1)
        z1, z0 = layer(x1, x0)
    assert torch.allclose(y0, z0, atol=1e-5) and torch.allclose(y1, z1, atol=1e-5)
    assert (y0 - x0).abs().max() > 1e-2  # the layer does something


def test_sequential_nn_init_is_the_identity_and_separate_mlps_are_distinct():
    torch.manual_seed(0)
    model = SAM(**{**SMALL, "nn_init": True, "separate_mlps": True})
    layer = model.layers[0]
    assert len({id(m) for m in layer.mlps}) == 4
    x0, x1 = torch.randn(1, 20, 32), torch.randn(1, 22, 32)
    with torch.no_grad():
        y0, y1 = layer(x0, x1)
    assert torch.equal(y0, x0) and torch.equal(y1, x1)


def test_qk_init_gain_starts_both_blocks_as_retrieval():
    model = SAM(**{**SMALL, "qk_init_gain": 4.0})
    layer, C = model.layers[1], 32
    w = layer.self_qkv.weight
    assert torch.equal(w[:C], w[C:2 * C]) and torch.equal(layer.cross_qk.weight, w[:C])
    assert torch.allclose(w[:C] @ w[:C].T, 16 * torch.eye(C), atol=1e-4)


def test_unknown_layer_type_is_one_clear_error():
    with pytest.raises(ValueError, match="layer_type must be one of"):
        SAM(layer_type="parallel")


def test_train_freeze_keeps_the_named_parameters(tiny_pairs, tmp_path):
    from sam.config import load_config
    from sam.io.weights import save_weights
    from sam.model import load_sam
    from samcli.main import app

    from test_train import TINY

    train, _ = tiny_pairs
    torch.manual_seed(0)
    start = SAM(load_config(TINY)["model"])
    save_weights(start, tmp_path / "start.safetensors")
    start = start.state_dict()
    base = ["train", "--config", str(TINY), "--data", str(train), "--quiet", "--set", "train.num_threads=1",
            "--max-steps", "3", "--set", "train.lr=1e-2", "--set", "train.warmup_steps=0",
            "--set", f"train.init_weights={tmp_path / 'start.safetensors'}"]
    runs = {}
    for name, extra in (("free", []), ("frozen", ["--set", "train.freeze=[layers.,input_proj]"])):
        r = CliRunner().invoke(app, base + ["--out", str(tmp_path / name), *extra])
        assert r.exit_code == 0, r.output
        state = load_sam(tmp_path / name / "model.safetensors")[0].state_dict()
        runs[name] = [k for k in state if not torch.equal(state[k], start[k])]
    assert runs["frozen"] and not [k for k in runs["frozen"] if k.startswith(("layers.", "input_proj"))]
    assert [k for k in runs["free"] if k.startswith("layers.")]
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "typo"), "--set", "train.freeze=[layer.]"])
    assert r.exit_code == 1 and "train.freeze: no model parameter starts with 'layer.'" in r.output
    assert "Traceback" not in r.output


def test_lightglue_start_command_writes_loadable_weights(tmp_path, lightglue):
    """`samcli lightglue-start`: LightGlue-ALIKED's transformer as SAM weights that load, with how they were made in
    their metadata; features of another descriptor size are one clear line and no file."""
    from sam.model import load_sam
    from samcli.main import app

    out = tmp_path / "start.safetensors"
    r = CliRunner().invoke(app, ["lightglue-start", "--dustbin", "7", "--out", str(out)])
    assert r.exit_code == 0, r.output
    model, meta = load_sam(out)
    assert meta["features"] == "aliked" and meta["lightglue_start"] == {"peer": "lightglue", "dustbin": 7.0, "seed": 0}
    assert model.conf["layer_type"] == "sequential" and model.conf["n_layers"] == 9
    assert model.conf["match_threshold"] == 0.2 and not model.conf["adaptive_heads"]
    assert json.dumps(meta["lightglue_start"])
    sift = tmp_path / "sift.safetensors"
    r = CliRunner().invoke(app, ["lightglue-start", "--dustbin", "12", "--features", "rootsift", "--theta", "0.3",
                                 "--out", str(sift)])
    assert r.exit_code == 0, r.output
    model, meta = load_sam(sift)
    assert meta["features"] == "rootsift" and model.conf["match_threshold"] == 0.3
    r = CliRunner().invoke(app, ["lightglue-start", "--dustbin", "7", "--features", "xfeat", "--out", str(tmp_path / "x.safetensors")])
    assert r.exit_code == 1 and r.stderr.strip().splitlines() == [
        "error: features 'xfeat': a LightGlue start takes 128-d descriptors (rootsift, sift, aliked, aliked-n16rot)"], r.stderr
    assert not (tmp_path / "x.safetensors").exists()
