"""Adaptive depth and width at inference (sam.model.adaptive): the copied heads give pretrained LightGlue's own
confidences, heads that never fire leave the output exactly as without them, a pruned keypoint is never matched and
the output keeps its full size, early stopping runs fewer layers, and configs that cannot work are one clear error."""
import copy

import pytest
import torch

from test_fast_paths import structured_model
from test_lightglue_start import SMALL, _random_image

from sam import SAM
from sam.model.adaptive import confidence_threshold, points_to_keep, should_stop
from sam.model.encoding import normalize_keypoints

ADAPTIVE = {**SMALL, "n_layers": 4, "adaptive_heads": True}


def _heads_set(model, confidence_bias: float, matchability_bias: float):
    """Heads with zero weights: every keypoint gets sigmoid(bias) as confidence and matchability."""
    with torch.no_grad():
        for lin in [*model.adaptive.token_confidence, *model.adaptive.matchability]:
            lin.weight.zero_()
        for lin in model.adaptive.token_confidence:
            lin.bias.fill_(confidence_bias)
        for lin in model.adaptive.matchability:
            lin.bias.fill_(matchability_bias)
    return model


def _with(model, **conf):
    model.conf = {**model.conf, **conf}
    return model


def test_confidence_threshold_and_rules_are_lightglues():
    assert confidence_threshold(0, 9) == pytest.approx(0.9)
    assert confidence_threshold(8, 9) == pytest.approx(0.8 + 0.1 * torch.exp(torch.tensor(-32 / 9)).item())
    c = torch.tensor([[0.95, 0.95, 0.5]])
    assert not should_stop(c, c, 0.9, 0.95) and should_stop(c[:, :2], c[:, :2], 0.9, 0.95)
    # padded keypoints do not count
    assert should_stop(c, c, 0.9, 0.95, torch.tensor([[True, True, False]]), torch.tensor([[True, True, False]]))
    keep = points_to_keep(torch.tensor([0.95, 0.95, 0.5]), torch.tensor([0.001, 0.5, 0.001]), 0.9, 0.99)
    assert keep.tolist() == [False, True, True]  # confident and unmatchable; matchable; not confident


def test_heads_that_never_fire_change_nothing(pair_factory):
    """Nobody confident: no early stop and (low confidence is never pruned) no pruning: the same output as the model
    without heads, on one pair and on a padded batch."""
    plain = structured_model(**{**SMALL, "n_layers": 4})
    model = _heads_set(structured_model(**ADAPTIVE, depth_confidence=0.95, width_confidence=0.99), -20.0, -20.0)
    model.load_state_dict({**model.state_dict(), **plain.state_dict()})
    data = pair_factory(M=60, N=50, dim=32, seed=3, outliers=0.3)[0]
    with torch.inference_mode():
        a, b = model(data), plain(data)
    assert a["stop"] == 4 and bool(a["kept0"].all()) and bool(a["kept1"].all())
    assert torch.equal(a["matches0"], b["matches0"]) and (b["matches0"] >= 0).sum() > 20
    assert torch.allclose(a["log_assignment"], b["log_assignment"], atol=1e-5)


def test_everyone_confident_stops_after_the_first_layer(pair_factory):
    model = _heads_set(structured_model(**ADAPTIVE, depth_confidence=0.95), 20.0, 20.0)
    data = pair_factory(M=40, N=40, dim=32, seed=1)[0]
    with torch.inference_mode():
        out = model(data)
        ran = _with(model, depth_confidence=-1.0)(data)
    assert out["stop"] == 1 and ran["stop"] == 4
    assert not torch.allclose(out["log_assignment"], ran["log_assignment"])  # three layers fewer


def test_pruned_keypoints_are_unmatched_and_outputs_keep_their_size(pair_factory, monkeypatch):
    """Everyone confident; after layer 1 the matchability head calls the second half of image 0's keypoints
    unmatchable: they leave the layers, are never matched, and every output keeps its full size."""
    model = _heads_set(structured_model(**ADAPTIVE, width_confidence=0.99), 20.0, 20.0)
    data = pair_factory(M=60, N=50, dim=32, seed=2, outliers=0.2)[0]
    first_half = torch.arange(60) < 30

    def matchable(layer, f):  # image 0 at full size (layer 1): by half; everything else: matchable
        return torch.where(first_half, 1.0, 0.0)[None] if f.shape[1] == 60 else torch.ones(f.shape[:2])

    monkeypatch.setattr(model.adaptive, "matchable", matchable)
    with torch.inference_mode():
        out = model(data)
    assert out["matches0"].shape == (1, 60) and out["log_assignment"].shape == (1, 61, 51)
    assert out["stop"] == 4 and out["kept0"][0].tolist() == first_half.tolist() and bool(out["kept1"].all())
    assert bool((out["matches0"][0, ~first_half] == -1).all())
    m1 = out["matches1"][0]
    assert bool(first_half[m1[m1 >= 0]].all())  # image 1 is matched only to kept keypoints
    assert (out["matches0"][0, first_half] >= 0).sum() > 10


def test_a_pair_gets_the_same_pruning_and_matches_in_a_batch_as_alone(pair_factory):
    """One pair cuts pruned tokens out of the layers, a batch masks them: the same keypoints pruned, the same
    matches, on a padded batch of pairs of different sizes."""
    from conftest import padded_batch

    torch.manual_seed(0)
    model = _heads_set(structured_model(**ADAPTIVE, width_confidence=0.9), 20.0, 0.0)
    with torch.no_grad():  # matchability read from the tokens, so that each keypoint gets its own
        for lin in model.adaptive.matchability:
            lin.weight.normal_(0, 0.5)
    shapes = [(50, 44), (36, 50)]
    pairs = [pair_factory(M=m, N=n, dim=32, seed=s, outliers=0.3)[0] for s, (m, n) in enumerate(shapes)]
    with torch.inference_mode():
        alone = [model(p) for p in pairs]
        batch = model(padded_batch(pairs))
    pruned = 0
    for b, ((m, n), one) in enumerate(zip(shapes, alone)):
        assert torch.equal(batch["kept0"][b, :m], one["kept0"][0]) and torch.equal(batch["kept1"][b, :n], one["kept1"][0])
        assert torch.equal(batch["matches0"][b, :m], one["matches0"][0])
        pruned += int((~one["kept0"]).sum() + (~one["kept1"]).sum())
        assert (one["matches0"] >= 0).sum() > 10
    assert pruned > 10  # the test prunes


def test_adaptive_configs_that_cannot_work_are_one_clear_error():
    with pytest.raises(ValueError, match="need adaptive_heads"):
        SAM(**SMALL, depth_confidence=0.95)
    with pytest.raises(ValueError, match="cannot be combined"):
        SAM(**SMALL, adaptive_heads=True, width_confidence=0.99, bidirectional=True)


def test_copied_heads_give_lightglues_confidences():
    """SAM's transformer on the transplanted weights (no group tokens): after every layer the copied heads give
    pretrained LightGlue's token confidence and matchability on the same keypoints."""
    import kornia.feature.lightglue as klg

    from sam.model.lightglue_start import sam_from_lightglue
    from sam.peers import load_lightglue

    lightglue = load_lightglue("lightglue", adaptive=False)
    sam = sam_from_lightglue(lightglue, dustbin=5.0, adaptive_heads=True).eval()
    a, b = _random_image(1, 150, 128, 0), _random_image(1, 130, 128, 1)
    with torch.inference_mode():
        x0, x1 = lightglue.input_proj(a["descriptors"]), lightglue.input_proj(b["descriptors"])
        e0 = lightglue.posenc(klg.normalize_keypoints(a["keypoints"], a["image_size"]))
        e1 = lightglue.posenc(klg.normalize_keypoints(b["keypoints"], b["image_size"]))
        n0, n1 = (normalize_keypoints(i["keypoints"], i["image_size"], 0.7) for i in (a, b))
        f0 = sam.posenc(sam.input_proj(a["descriptors"]), n0, torch.ones(1, 150))
        f1 = sam.posenc(sam.input_proj(b["descriptors"]), n1, torch.ones(1, 130))
        r0, r1 = sam.rotary(n0, 0), sam.rotary(n1, 0)
        for i in range(len(sam.layers) - 1):
            x0, x1 = lightglue.transformers[i](x0, x1, e0, e1)
            f0, f1 = sam.layers[i](f0, f1, fast=True, rope0=r0, rope1=r1)
            t0, t1 = lightglue.token_confidence[i](x0, x1)
            assert torch.allclose(sam.adaptive.confidence(i, f0), t0, atol=1e-3)
            assert torch.allclose(sam.adaptive.confidence(i, f1), t1, atol=1e-3)
            assert torch.allclose(sam.adaptive.matchable(i, f0), lightglue.log_assignment[i].get_matchability(x0),
                                  atol=1e-3)
        assert t0.std() > 0.01  # trained heads, not a constant


def test_release_with_width_confidence_adds_lightglues_heads_and_refuses_other_models(tmp_path):
    """`samcli release --width-confidence` on a LightGlue start (`samcli lightglue-start`): LightGlue-ALIKED's heads
    copied, every other tensor kept; on weights whose transformer is not LightGlue's one line and no file."""
    from typer.testing import CliRunner

    from sam.io.weights import save_weights
    from sam.model import load_sam
    from sam.peers import load_lightglue
    from samcli.main import app

    start = tmp_path / "start.safetensors"
    r = CliRunner().invoke(app, ["lightglue-start", "--dustbin", "7", "--out", str(start)])
    assert r.exit_code == 0, r.output
    release = ["--theta", "0.2", "--threshold-from", "test", "--recipe", "test", "--data", "test"]
    out = tmp_path / "adaptive.safetensors"
    r = CliRunner().invoke(app, ["release", str(start), "--out", str(out), "--width-confidence", "0.99",
                                 "--depth-confidence", "0.9", *release])
    assert r.exit_code == 0, r.output
    model, meta = load_sam(out)
    before = load_sam(start)[0].state_dict()
    lg = load_lightglue("lightglue", adaptive=False).state_dict()
    assert model.conf["adaptive_heads"] and model.conf["width_confidence"] == 0.99 and model.conf["depth_confidence"] == 0.9
    assert meta["features"] == "aliked" and meta["lightglue_start"]["dustbin"] == 7.0
    assert torch.equal(model.adaptive.matchability[3].weight, lg["log_assignment.3.matchability.weight"])
    assert torch.equal(model.adaptive.token_confidence[7].bias, lg["token_confidence.7.token.0.bias"])
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in before.items())
    own = tmp_path / "own.safetensors"  # SAM's own transformer (the CPU recipe's shape), not a LightGlue start
    save_weights(SAM(input_dim=128, descriptor_dim=128, n_layers=4, num_heads=4), own, {"features": "rootsift"})
    r = CliRunner().invoke(app, ["release", str(own), "--out",
                                 str(tmp_path / "no.safetensors"), "--width-confidence", "0.99", *release])
    assert r.exit_code == 1 and "Traceback" not in r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "not a LightGlue start" in lines[0], r.stderr
    assert not (tmp_path / "no.safetensors").exists()


def _deterministic_training(monkeypatch):
    """Training mode without the Gumbel noise of the hard group assignment, so two forwards can be compared."""
    import sam.model.grouping as grouping

    monkeypatch.setattr(grouping, "gumbel_like", torch.zeros_like)


@pytest.mark.parametrize("bidirectional", [False, True])
def test_deep_supervision_scores_every_layer_as_the_truncated_model(pair_factory, monkeypatch, bidirectional):
    """Layer i's assignment under deep supervision is what the same weights give with only layers 1..i (the head
    shared), and "total" is the mean of every layer's Loss_m + lambda_g Loss_g; without it the loss is the last
    layer's alone."""
    _deterministic_training(monkeypatch)
    model = structured_model(**ADAPTIVE, deep_supervision=True, bidirectional=bidirectional).train()
    data, gt0, gt1 = pair_factory(B=2, M=40, N=36, dim=32, seed=3, outliers=0.2)
    gt = {"gt_matches0": gt0, "gt_matches1": gt1}
    out = model(data)
    assert len(out["layers"]) == 3
    totals = []
    for i, layer in enumerate(out["layers"]):
        truncated = _with(copy.deepcopy(model), deep_supervision=False)
        truncated.layers = truncated.layers[:i + 1]
        ref = truncated(data)
        assert torch.allclose(layer["log_assignment"], ref["log_assignment"], atol=1e-5)
        totals.append(truncated.loss(ref, gt)["total"])
    plain = _with(copy.deepcopy(model), deep_supervision=False)
    last = plain(data)
    assert "layers" not in last and torch.allclose(out["log_assignment"], last["log_assignment"])
    totals.append(plain.loss(last, gt)["total"])
    losses = model.loss(out, gt)
    matching = losses["total"] - losses["adaptive"]
    assert torch.allclose(matching, torch.stack(totals).mean(0), atol=1e-4)
    assert not torch.allclose(matching, totals[-1])


def test_deep_supervision_trains_the_heads_on_their_own_loss(pair_factory, monkeypatch):
    """With adaptive_heads the heads' loss reaches the heads only (they read detached tokens), the matching loss
    never reaches them, and its targets are LightGlue's: a layer whose assignment is the final one makes every
    keypoint confident (BCE against 1), a keypoint the final output matches is matchable."""
    from sam.model.losses import matchability_loss, token_confidence_loss

    _deterministic_training(monkeypatch)
    model = structured_model(**ADAPTIVE, deep_supervision=True).train()
    data, gt0, gt1 = pair_factory(B=2, M=40, N=36, dim=32, seed=3, outliers=0.2)
    out = model(data)
    losses = model.loss(out, {"gt_matches0": gt0, "gt_matches1": gt1})
    heads = set(n for n, _ in model.adaptive.named_parameters(prefix="adaptive"))
    params = dict(model.named_parameters())
    torch.autograd.backward(losses["adaptive"].sum(), inputs=list(params.values()), retain_graph=True)
    reached = {n for n, p in params.items() if p.grad is not None and p.grad.abs().sum() > 0}
    assert reached == heads
    model.zero_grad(set_to_none=True)
    (losses["total"] - losses["adaptive"]).sum().backward()
    assert all(params[n].grad is None or not params[n].grad.any() for n in heads)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for n, p in params.items() if n.startswith("layers.0."))

    logits = torch.tensor([[2.0, -1.0, 0.5]])
    valid = torch.ones(1, 3, dtype=torch.bool)
    la = torch.randn(1, 4, 4)
    softplus = torch.nn.functional.softplus
    assert torch.allclose(token_confidence_loss(logits, logits, la, la, valid, valid), softplus(-logits).mean(-1))
    matched = torch.tensor([[0, -1, 2]])
    expected = torch.stack([softplus(-logits[0, 0]), softplus(logits[0, 1]), softplus(-logits[0, 2])]).mean()
    assert torch.allclose(matchability_loss(logits, logits, matched, matched, valid, valid), expected)
