"""The matcher's contract: shapes, Sinkhorn marginals, mutual matches, equivariance, masks, gradients."""
import copy

import pytest
import torch

from conftest import padded_batch
from sam import SAM
from sam.model.sinkhorn import log_optimal_transport

SMALL = dict(input_dim=32, descriptor_dim=32, n_layers=2, num_heads=2, sinkhorn_iterations=50)


def small_model(seed=0, **kw):
    torch.manual_seed(seed)
    return SAM(**{**SMALL, **kw}).eval()


def test_paper_config_and_parameter_count(capsys):
    model = SAM()
    assert model.conf["descriptor_dim"] == 256 and model.conf["n_layers"] == 9
    assert model.conf["num_heads"] == 4 and model.conf["num_groups"] == 2 and model.conf["match_threshold"] == 0.2
    n = sum(p.numel() for p in model.parameters())
    with capsys.disabled():
        print(f"\nSAM paper config: {n / 1e6:.2f}M parameters (paper: 14.8M)")
    assert 13.5e6 < n < 16.0e6


def test_overrides_and_unknown_keys():
    m = SAM(input_dim=128, n_layers=6, descriptor_dim=128, sinkhorn_iterations=100)
    assert len(m.layers) == 6 and m.conf["input_dim"] == 128
    with pytest.raises(ValueError):
        SAM(not_a_key=1)


def test_output_shapes(pair_factory):
    data, _, _ = pair_factory(B=2, M=20, N=17)
    out = small_model()(data)
    assert out["matches0"].shape == (2, 20) and out["matches0"].dtype == torch.long
    assert out["matches1"].shape == (2, 17)
    assert out["matching_scores0"].shape == (2, 20)
    assert out["log_assignment"].shape == (2, 21, 18)
    assert out["group_probs0"].shape == (2, 20, 2) and out["group_probs1"].shape == (2, 17, 2)
    assert out["groups0"].shape == (2, 20) and out["groups0"].max() <= 1
    assert torch.allclose(out["group_probs0"].sum(-1), torch.ones(2, 20), atol=1e-5)


def test_sinkhorn_marginals(pair_factory):
    data, _, _ = pair_factory(B=2, M=30, N=25)
    out = small_model(sinkhorn_iterations=200)(data)
    P = out["log_assignment"].exp()
    assert torch.allclose(P[:, :30, :].sum(-1), torch.ones(2, 30), atol=1e-3)   # each real row
    assert torch.allclose(P[:, :, :25].sum(-2), torch.ones(2, 25), atol=1e-3)   # each real column


def test_sinkhorn_masks_equal_unpadded():
    torch.manual_seed(0)
    scores = torch.randn(1, 6, 5)
    padded = torch.cat([scores, torch.randn(1, 3, 5)], 1)
    padded = torch.cat([padded, torch.randn(1, 9, 2)], 2)
    m0 = torch.tensor([[True] * 6 + [False] * 3])
    m1 = torch.tensor([[True] * 5 + [False] * 2])
    ref = log_optimal_transport(scores, torch.tensor(1.0), 50)
    out = log_optimal_transport(padded, torch.tensor(1.0), 50, m0, m1)
    assert torch.allclose(out[0, :6, :5], ref[0, :6, :5], atol=1e-4)
    assert torch.allclose(out[0, :6, -1], ref[0, :6, -1], atol=1e-4)
    assert torch.allclose(out[0, -1, :5], ref[0, -1, :5], atol=1e-4)


def test_matches_are_mutual_and_thresholded(pair_factory):
    data, _, _ = pair_factory(B=2, M=40, N=40, outliers=0.3)
    model = small_model(alpha_init=30.0, nn_init=True)
    out = model(data)
    m0, m1 = out["matches0"], out["matches1"]
    assert (m0 >= 0).any(), "an NN-initialised model must match the noisy copies"
    for b in range(2):
        for i, j in enumerate(m0[b].tolist()):
            if j >= 0:
                assert m1[b, j] == i
                assert out["matching_scores0"][b, i] > model.conf["match_threshold"]
        assert ((m1[b] >= 0).sum() == (m0[b] >= 0).sum())


def test_nn_init_recovers_true_matches(pair_factory):
    data, gt0, _ = pair_factory(B=1, M=50, outliers=0.2, noise=0.05)
    out = SAM(**SMALL, alpha_init=30.0, nn_init=True).eval()(data)
    pos = gt0 >= 0
    assert (out["matches0"][pos] == gt0[pos]).float().mean() > 0.9


def test_permuting_image1_permutes_matches(pair_factory):
    data, _, _ = pair_factory(B=1, M=30, N=30)
    model = small_model(alpha_init=30.0, nn_init=True)
    out = model(data)
    perm = torch.randperm(30, generator=torch.Generator().manual_seed(3))
    data2 = copy.deepcopy(data)
    for k in ("keypoints", "descriptors", "scores"):
        data2["image1"][k] = data["image1"][k][:, perm]
    out2 = model(data2)
    inv = torch.argsort(perm)
    m0 = out["matches0"][0]
    m0p = out2["matches0"][0]
    expected = torch.where(m0 >= 0, inv[m0.clamp(min=0)], torch.full_like(m0, -1))
    assert torch.equal(m0p, expected)
    assert torch.allclose(out2["log_assignment"][0, :-1, :-1], out["log_assignment"][0, :-1, :-1][:, perm], atol=1e-4)


def test_padding_masks_give_same_matches_as_single_pairs(pair_factory):
    model = small_model(alpha_init=30.0, nn_init=True)
    a, _, _ = pair_factory(M=20, N=18, seed=1)
    b, _, _ = pair_factory(M=13, N=25, seed=2)
    single = [model(x) for x in (a, b)]
    out = model(padded_batch([a, b]))
    for i, (x, ref) in enumerate(zip((a, b), single)):
        m, n = x["image0"]["keypoints"].shape[1], x["image1"]["keypoints"].shape[1]
        assert torch.equal(out["matches0"][i, :m], ref["matches0"][0])
        assert (out["matches0"][i, m:] == -1).all() and (out["matches1"][i, n:] == -1).all()
        assert torch.allclose(out["log_assignment"][i, :m, :n], ref["log_assignment"][0, :m, :n], atol=1e-4)
        assert torch.allclose(out["group_probs0"][i, :m], ref["group_probs0"][0], atol=1e-5)


@pytest.mark.parametrize("M,N", [(0, 5), (5, 0), (0, 0), (1, 1), (2, 3)])
def test_empty_and_tiny_inputs(M, N, pair_factory):
    model = small_model()
    data = {f"image{i}": {"keypoints": torch.rand(1, n, 2) * 100, "descriptors": torch.randn(1, n, 32),
                          "image_size": torch.tensor([[100.0, 100.0]])} for i, n in ((0, M), (1, N))}
    out = model(data)
    assert out["matches0"].shape == (1, M) and out["matches1"].shape == (1, N)
    assert out["log_assignment"].shape == (1, M + 1, N + 1)
    assert not torch.isnan(out["log_assignment"]).any()
    if M == 0 or N == 0:
        assert (out["matches0"] == -1).all() and (out["matches1"] == -1).all()
    model.train()
    out = model(data)
    loss = model.loss(out, {"gt_matches0": torch.full((1, M), -1), "gt_matches1": torch.full((1, N), -1)})
    assert torch.isfinite(loss["total"]).all()


def test_eval_is_deterministic_training_is_noisy(pair_factory):
    data, _, _ = pair_factory(B=1, M=30)
    model = small_model()
    a, b = model(data), model(data)
    assert torch.equal(a["log_assignment"], b["log_assignment"])
    model.train()
    torch.manual_seed(0)
    c = model(data)["group_tokens0"]
    d = model(data)["group_tokens0"]
    assert not torch.allclose(c, d), "Gumbel noise should change the hard assignment in training"


def test_straight_through_gradients_reach_selection_and_assignment(pair_factory):
    data, gt0, gt1 = pair_factory(B=2, M=24)
    model = small_model().train()
    out = model(data)
    model.loss(out, {"gt_matches0": gt0, "gt_matches1": gt1})["match"].mean().backward()
    for name in ("group_selection.score.weight", "grouping.assign_q.weight", "grouping.assign_k.weight",
                 "grouping.assign_v.weight", "beta", "log_alpha", "dustbin"):
        grad = dict(model.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_no_group_score_variant_ignores_group_path(pair_factory):
    data, _, _ = pair_factory(B=1, M=25)
    model = small_model(group_score=False)
    ref = model(data)["log_assignment"]
    with torch.no_grad():
        for p in list(model.grouping.parameters()) + list(model.group_proj.parameters()):
            p.add_(torch.randn_like(p))
        model.beta.fill_(100.0)
    assert torch.allclose(model(data)["log_assignment"], ref)
    full = small_model(group_score=True)
    out = full(data)["log_assignment"]
    with torch.no_grad():
        full.beta.fill_(100.0)
    assert not torch.allclose(full(data)["log_assignment"], out)


SWITCHES = [{"group_token": "selection"}, {"group_token": "random"}, {"group_token": "learnable"},
            {"pre_attention": False}, {"spatial_mlp": False}, {"channel_mlp": False}, {"hard_assignment": False},
            {"group_score": False}]


@pytest.mark.parametrize("mode, switch", [(m, s) for m in ("selection", "random", "learnable") for s in SWITCHES
                                          if s.get("group_token") != m])
def test_each_ablation_switch_changes_the_model_and_trains(mode, switch, pair_factory):
    """Against the full model of the same group-token mode and the same weights where both have them, a switch
    removes or adds parameters or changes the assignment; the switched model still trains (finite loss,
    gradients)."""
    data, gt0, gt1 = pair_factory(B=2, M=16)
    full, switched = small_model(group_token=mode).train(), small_model(**{"group_token": mode, **switch}).train()
    a, b = full.state_dict(), switched.state_dict()
    shared = {k: v for k, v in a.items() if k in b and b[k].shape == v.shape}
    switched.load_state_dict({**b, **shared})
    outputs = []
    for model in (full, switched):
        torch.manual_seed(1)  # the same Gumbel noise and random tokens for both
        outputs.append(model(data)["log_assignment"])
    changed_params = set(a) != set(b) or len(shared) < len(a)
    assert changed_params or not torch.allclose(outputs[0], outputs[1], atol=1e-5), "the switch changes nothing"
    loss = switched.loss(switched(data), {"gt_matches0": gt0, "gt_matches1": gt1})["total"].mean()
    loss.backward()
    grads = [p.grad for p in switched.parameters() if p.grad is not None]
    assert torch.isfinite(loss) and grads and all(torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


def test_loss_terms_are_the_paper_equations():
    """Loss_m and Loss_g against a hand computation on a 2x2 problem."""
    from sam.model.losses import group_loss, match_loss

    logp = torch.log(torch.tensor([[[0.7, 0.1, 0.2], [0.1, 0.3, 0.6], [0.2, 0.6, 0.2]]]))
    gt0, gt1 = torch.tensor([[0, -1]]), torch.tensor([[0, -1]])
    expected = -(torch.log(torch.tensor(0.7)) + torch.log(torch.tensor(0.6)) + torch.log(torch.tensor(0.6)))
    assert torch.allclose(match_loss(logp, gt0, gt1), expected.reshape(1))
    lg0 = torch.log(torch.tensor([[[0.9, 0.1], [0.3, 0.7]]]))
    lg1 = torch.log(torch.tensor([[[0.8, 0.2], [0.4, 0.6]]]))
    expected_g = -(torch.log(torch.tensor(0.9)) + torch.log(torch.tensor(0.8))) - torch.log(torch.tensor(0.7)) - torch.log(torch.tensor(0.6))
    assert torch.allclose(group_loss(lg0, lg1, gt0, gt1), expected_g.reshape(1))
    # ignored points (-2) do not count
    assert torch.allclose(match_loss(logp, torch.tensor([[0, -2]]), torch.tensor([[0, -2]])), -torch.log(torch.tensor([0.7])))


def test_tiny_model_learns_synthetic_matching(pair_factory):
    """~200 steps on random keypoints where image1 is a permuted noisy copy: > 90% of true matches on
    average over three seeds. lr 3e-3: at 1e-2 the runs are chaotic (single seeds 82-97%, and the mean of three
    89.9% on an AMD EPYC's fp32 kernels); at 3e-3 the seeds land at 94-99.5% (mean 96.2% there)."""
    recovered = []
    for seed in range(3):
        torch.manual_seed(seed)
        model = SAM(input_dim=32, descriptor_dim=32, n_layers=1, num_heads=2, sinkhorn_iterations=20)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for step in range(200):
            data, gt0, gt1 = pair_factory(B=8, M=32, seed=1000 + step, noise=0.1)
            model.train()
            loss = model.loss(model(data), {"gt_matches0": gt0, "gt_matches1": gt1})["total"].mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()
        data, gt0, _ = pair_factory(B=8, M=32, seed=99, noise=0.1)
        with torch.no_grad():
            out = model(data)
        pos = gt0 >= 0
        recovered.append((out["matches0"][pos] == gt0[pos]).float().mean().item())
    assert sum(recovered) / 3 > 0.9, recovered


def test_bidirectional_gives_the_same_matches_in_either_order(pair_factory):
    """With `bidirectional`, exchanging the images transposes the assignment; the one-way model (separate MLPs for
    image 0 and image 1, random weights) does not."""
    data, _, _ = pair_factory(B=2, M=30, N=24, seed=4)
    swapped = {"image0": data["image1"], "image1": data["image0"]}
    with torch.no_grad():
        for bidirectional in (True, False):
            model = small_model(seed=1, alpha_init=30.0, nn_init=True, bidirectional=bidirectional, sinkhorn_iterations=200)
            for mlp in (model.layers[0].mlp0, model.layers[0].mlp1):  # nn_init zeroes the residual branches: undo
                torch.nn.init.normal_(mlp[-1].weight, std=0.02)
            model.layers[0].mlp1[-1].weight.data *= 2.0  # the two MLPs differ
            a, b = model(data), model(swapped)
            same = torch.allclose(a["log_assignment"], b["log_assignment"].transpose(1, 2), atol=1e-3)
            if bidirectional:
                assert same
                assert torch.equal(a["matches0"], b["matches1"]) and torch.equal(a["matches1"], b["matches0"])
                assert int((a["matches0"] >= 0).sum()) > 10
            else:
                assert not same


def test_shared_mlps_treat_both_images_alike_and_save(pair_factory, tmp_path):
    """separate_mlps=False: one MLP for both images, so exchanging the images transposes the network's scores
    (no bidirectional scoring needed) and gives the same matches; the model saves and loads (one set of MLP
    weights, no second key for the same tensors)."""
    from sam.io.weights import save_weights
    from sam.model import load_sam

    data, _, _ = pair_factory(B=2, M=30, N=24, seed=4)
    swapped = {"image0": data["image1"], "image1": data["image0"]}
    model = small_model(seed=1, alpha_init=30.0, nn_init=True, separate_mlps=False, sinkhorn_iterations=200)
    for layer in model.layers:  # nn_init zeroes the residual branches: undo
        torch.nn.init.normal_(layer.mlp0[-1].weight, std=0.02)
    assert model.layers[0].mlps[1] is model.layers[0].mlp0
    assert not any(".mlp1." in k for k in model.state_dict())
    with torch.no_grad():
        s, _ = model._network(data, fast=False)
        s_swapped, _ = model._network(swapped, fast=False)
        # float rounding differs between the orders (scores up to ~13 here): equal to 1e-3 of their range
        assert torch.allclose(s, s_swapped.transpose(1, 2), atol=2e-2)
        a, b = model(data), model(swapped)
    assert torch.equal(a["matches0"], b["matches1"]) and torch.equal(a["matches1"], b["matches0"])
    assert int((a["matches0"] >= 0).sum()) > 10
    save_weights(model, tmp_path / "shared.safetensors")
    loaded, _ = load_sam(tmp_path / "shared.safetensors", "cpu", inference_dtype="float32")
    with torch.no_grad():
        assert torch.equal(loaded(data)["matches0"], a["matches0"])


def _attention_entropy(model, data: dict) -> list[dict]:
    """Per layer of `model` on `data`: {"self", "cross"}, the mean entropy (nats) of image 0's attention rows over its
    real tokens (rotated as the layer rotates them), recomputed from each layer's inputs."""
    from sam.model.encoding import apply_rotary

    rows = []

    def entropy(q, k, query_mask, key_mask):
        logits = (q @ k.transpose(-1, -2)) / q.shape[-1] ** 0.5
        p = logits.masked_fill(~key_mask[:, None, None, :], float("-inf")).softmax(-1)
        h = -(p * p.clamp_min(1e-30).log()).sum(-1).mean(1)  # [B, M']
        return float(h[query_mask].mean())

    def hook(layer, args, kwargs, out):
        x0, x1 = args[:2]
        m0, m1 = (m if m is not None else torch.ones(x.shape[:2], dtype=torch.bool) for m, x in zip(args[2:4], (x0, x1)))
        q0, k0, _ = layer._qkv(x0)
        _, k1, _ = layer._qkv(x1)
        rope0 = kwargs.get("rope0")
        q0s, k0s = (q0, k0) if rope0 is None else (apply_rotary(q0, rope0), apply_rotary(k0, rope0))
        rows.append({"self": entropy(q0s, k0s, m0, m0), "cross": entropy(q0, k1, m0, m1)})

    handles = [layer.register_forward_hook(hook, with_kwargs=True) for layer in model.layers]
    try:
        with torch.inference_mode():
            model(data)
    finally:
        for h in handles:
            h.remove()
    return rows


def test_qk_init_gain_keeps_the_nn_start_and_makes_attention_attend(pair_factory):
    """qk_init_gain: with nn_init the untrained model still gives the nearest-neighbour assignment (residual
    branches are zero), every tensor but Q / K is what the same seed gives without it, and attention on
    unit-norm descriptors is far from uniform (torch's init: within 1 % of log N')."""
    import math

    def layer0(model):  # (self, cross) entropy of layer 0
        row = _attention_entropy(model, data)[0]
        return row["self"], row["cross"]

    data, _, _ = pair_factory(B=2, M=40, N=40, dim=32, seed=5)
    plain = small_model(seed=2, nn_init=True, alpha_init=30.0)
    gained = small_model(seed=2, nn_init=True, alpha_init=30.0, qk_init_gain=16.0)
    a, b = plain.state_dict(), gained.state_dict()
    assert [k for k in a if not torch.equal(a[k], b[k])] == [f"layers.{i}.qkv.{p}" for i in range(2) for p in ("weight", "bias")]
    with torch.no_grad():
        assert torch.allclose(plain(data)["log_assignment"], gained(data)["log_assignment"], atol=1e-5)
    uniform = math.log(40 + plain.conf["num_groups"])
    assert min(layer0(plain)) > 0.99 * uniform
    assert max(layer0(gained)) < 0.8 * uniform
