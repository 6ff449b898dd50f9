"""Fast paths give the reference results: at inference shared-exp / flash cross-attention, folded
projections, exp-domain Sinkhorn (fp32, and bf16 autocast within a stated agreement); in training the
exp-domain Sinkhorn and the flash cross-attention give the reference's loss and gradients."""
import copy

import pytest
import torch

from conftest import padded_batch

from sam import SAM
from sam.model import attention
from sam.model.sinkhorn import exp_optimal_transport, log_optimal_transport, transport_problem

SMALL = dict(input_dim=32, descriptor_dim=64, n_layers=2, num_heads=4, sinkhorn_iterations=50)


def structured_model(seed=0, **kw):
    """NN-initialised (so the noisy copies match) with small random residual branches (so that the
    attention layers actually change the features and a wrong fast path would show)."""
    torch.manual_seed(seed)
    model = SAM(**{**SMALL, "alpha_init": 30.0, "nn_init": True, "inference_dtype": "float32", **kw}).eval()
    with torch.no_grad():
        for layer in model.layers:
            for m in layer.mlps:
                m[-1].weight.normal_(0, 0.05)
        model.posenc.merge[-1].weight.normal_(0, 0.02)
    return model


def reference_of(model):
    ref = copy.deepcopy(model)
    ref.conf = {**model.conf, "fast_inference": False, "sinkhorn_mode": "log"}
    return ref


def assert_fast_equals_reference(model, pair_factory, shapes, message=""):
    """The model's fast path against its reference on a padded batch of random pairs of `shapes` [(M, N), ...]:
    enough matches to mean something, and the same output. -> (batch, fast output)."""
    ref = reference_of(model)
    pairs = [pair_factory(M=m, N=n, dim=32, seed=s, outliers=0.3)[0] for s, (m, n) in enumerate(shapes)]
    batch = padded_batch(pairs)
    with torch.inference_mode():
        fast_out, ref_out = model(batch), ref(batch)
    assert (ref_out["matches0"] >= 0).sum() > 30, message
    assert_same_output(fast_out, ref_out, shapes)
    return batch, fast_out


def assert_same_output(fast, ref, sizes=None, atol=1e-3):
    """matches0/1 equal, log_assignment close on the valid entries (real rows/cols and dustbins)."""
    assert torch.equal(fast["matches0"], ref["matches0"])
    assert torch.equal(fast["matches1"], ref["matches1"])
    B = fast["log_assignment"].shape[0]
    for b in range(B):
        m, n = sizes[b] if sizes else (fast["matches0"].shape[1], fast["matches1"].shape[1])
        rows = list(range(m)) + [-1]
        cols = list(range(n)) + [-1]
        lf = fast["log_assignment"][b][rows][:, cols]
        lr = ref["log_assignment"][b][rows][:, cols]
        assert torch.allclose(lf, lr, atol=atol, rtol=1e-4), (lf - lr).abs().max()
        assert torch.allclose(fast["group_probs0"][b, :m], ref["group_probs0"][b, :m], atol=1e-4)


@pytest.mark.parametrize("branch", ["shared_exp", "flash", "chunked"])
def test_fast_model_equals_reference_on_padded_batch(pair_factory, monkeypatch, branch):
    per_pair = 4 * 62 * 56  # heads * (M + k) * (N + k) of the padded batch below
    limit = {"shared_exp": 10 ** 9, "flash": 0, "chunked": per_pair}[branch]  # chunked: one pair per chunk
    monkeypatch.setattr(attention, "SHARED_EXP_MAX_ELEMENTS", limit)
    assert_fast_equals_reference(structured_model(), pair_factory, [(60, 54), (41, 50), (60, 30)],
                                 "the structured inputs must produce matches")


def test_fast_path_is_used_only_without_autograd(pair_factory, monkeypatch):
    calls = []
    real = attention.fast_cross_attention
    monkeypatch.setattr(attention, "fast_cross_attention", lambda *a, **k: calls.append(1) or real(*a, **k))
    model = structured_model()
    data, _, _ = pair_factory(M=30, dim=32)
    model(data)  # eval mode, autograd on: reference path
    model.train()
    out = model(data)
    model.loss(out, {"gt_matches0": torch.full((1, 30), -1), "gt_matches1": torch.full((1, 30), -1)})["total"].sum().backward()
    assert not calls
    model.eval()
    with torch.no_grad():
        model(data)
    assert len(calls) == model.conf["n_layers"]


def test_training_forward_and_gradients_are_unchanged_by_the_switch(pair_factory):
    """With autograd on, fast_inference has no effect at all: identical outputs and gradients."""
    data, gt0, gt1 = pair_factory(M=30, dim=32)
    grads = []
    for flag in (True, False):
        model = structured_model(fast_inference=flag, sinkhorn_mode="exp" if flag else "log").train()
        torch.manual_seed(5)  # Gumbel noise
        out = model(data)
        model.loss(out, {"gt_matches0": gt0, "gt_matches1": gt1})["total"].sum().backward()
        grads.append({k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys()
    for k in grads[0]:
        assert torch.equal(grads[0][k], grads[1][k]), k


def test_paper_config_fast_equals_reference(pair_factory):
    torch.manual_seed(0)
    model = structured_model(input_dim=256, descriptor_dim=256, n_layers=9, sinkhorn_iterations=100)
    assert model.conf["num_heads"] == 4 and model.conf["num_groups"] == 2
    ref = reference_of(model)
    data, _, _ = pair_factory(M=128, N=120, dim=256, seed=3, outliers=0.3)
    with torch.inference_mode():
        fast_out, ref_out = model(data), ref(data)
    assert (ref_out["matches0"] >= 0).sum() > 40
    assert_same_output(fast_out, ref_out)


def test_folded_projection_cache_follows_new_weights(pair_factory):
    model = structured_model()
    data, _, _ = pair_factory(M=40, dim=32)
    with torch.inference_mode():
        model(data)  # fills the cache
    other = structured_model(seed=1)
    model.load_state_dict(other.state_dict())
    with torch.inference_mode():
        assert_same_output(model(data), reference_of(other)(data))


def test_parameter_names_unchanged():
    names = list(SAM(**SMALL).state_dict())
    assert names == list(SAM(**SMALL, fast_inference=False).state_dict())
    assert not any("fold" in n or "cache" in n for n in names)


def _scores(B, M, N, seed, scale=3.0):
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(B, M, N, generator=g) * scale
    for b in range(B):  # a partial permutation of strong matches
        k = min(M, N) // 2
        s[b, torch.randperm(M, generator=g)[:k], torch.randperm(N, generator=g)[:k]] += 4 * scale
    return s


@pytest.mark.parametrize("scale", [1.0, 3.0, 25.0])  # 25: scalings leave e^+-30, absorption kicks in
def test_exp_sinkhorn_equals_log_sinkhorn(scale):
    scores = _scores(2, 40, 33, seed=1, scale=scale)
    m0 = torch.stack([torch.arange(40) < 40, torch.arange(40) < 31])
    m1 = torch.stack([torch.arange(33) < 25, torch.arange(33) < 33])
    bin_ = torch.tensor(1.0)
    ref = log_optimal_transport(scores, bin_, 100, m0, m1)
    out = exp_optimal_transport(scores, bin_, 100, m0, m1)
    valid = torch.cat([m0, m0.new_ones(2, 1)], 1)[:, :, None] & torch.cat([m1, m1.new_ones(2, 1)], 1)[:, None, :]
    assert torch.isfinite(out).all()
    assert torch.allclose(out[valid], ref[valid], atol=1e-3, rtol=1e-5), (out[valid] - ref[valid]).abs().max()
    assert (out[~valid] < -1e8).all()


def test_exp_sinkhorn_wide_score_range_like_a_trained_model():
    """Scores spanning hundreds (as trained matchers give): most of K lies far below e^-87, where the
    floor and the spread control take over; still the reference's result."""
    g = torch.Generator().manual_seed(4)
    f0, f1 = torch.randn(1, 300, 64, generator=g), torch.randn(1, 280, 64, generator=g)
    src, dst = torch.randperm(300, generator=g)[:200], torch.randperm(280, generator=g)[:200]
    f1[0, dst] = f0[0, src] + 0.3 * torch.randn(200, 64, generator=g)
    scores = 16 * (f0 @ f1.transpose(1, 2)) / 8  # about -75 .. 205, like descriptor dot products x alpha
    bin_ = torch.tensor(1.0)
    ref = log_optimal_transport(scores, bin_, 100)
    out = exp_optimal_transport(scores, bin_, 100)
    assert (scores - scores.amax(2, keepdim=True) < -87).float().mean() > 0.5
    assert torch.allclose(out, ref, atol=2e-3, rtol=1e-5), (out - ref).abs().max()


@pytest.mark.parametrize("scale", [1.0, 3.0, 25.0])  # 25: foldings between the hand-written segments
def test_exp_sinkhorn_backward_equals_the_log_reference(scale, monkeypatch):
    """Training's exp-domain Sinkhorn (its scaling updates with the hand-written backward) against autograd
    through the log-space reference, in float64 on a masked batch: the same gradients with respect to the
    scores and the dustbin (1e-8 relative)."""
    from sam.model import sinkhorn

    statuses = []
    real = sinkhorn._ScalingUpdates.apply
    monkeypatch.setattr(sinkhorn._ScalingUpdates, "apply",
                        lambda *a: (real(*a), statuses.append(a[-1]["status"]))[0])
    m0 = torch.stack([torch.arange(40) < 40, torch.arange(40) < 31])
    m1 = torch.stack([torch.arange(33) < 25, torch.arange(33) < 33])
    weights = torch.randn(2, 41, 34, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    grads = []
    for transport in (exp_optimal_transport, log_optimal_transport):
        scores = _scores(2, 40, 33, seed=1, scale=scale).double().requires_grad_()
        bin_ = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
        out = transport(scores, bin_, 25, m0, m1)
        valid = out > -1e8
        (out.clamp(min=-1e3) * weights * valid).sum().backward()  # any loss of the valid entries
        grads.append(torch.cat([scores.grad.flatten(), bin_.grad.flatten()]))
    assert statuses and statuses[-1] == "done"
    assert ("fold" in statuses) == (scale == 25.0)
    assert (grads[0] - grads[1]).norm() <= 1e-8 * grads[1].norm(), (grads[0] - grads[1]).norm() / grads[1].norm()


@pytest.mark.parametrize("tol", [1e-2, 1e-3])
def test_early_stopped_sinkhorn_meets_marginals(tol):
    scores = _scores(2, 64, 50, seed=2)
    bin_ = torch.tensor(1.0)
    full = exp_optimal_transport(scores, bin_, 1000)
    for transport in (exp_optimal_transport, log_optimal_transport):
        out = transport(scores, bin_, 1000, tol=tol)
        _, log_mu, log_nu, norm, _, _ = transport_problem(scores, bin_)
        P = (out + norm[:, None, None]).exp()  # back to the unscaled plan
        assert (P.sum(2) - log_mu.exp()).abs().sum(1).max() < tol
        assert (P.sum(1) - log_nu.exp()).abs().sum(1).max() < 1e-4  # columns exact after the last update
        assert not torch.allclose(out, full, atol=1e-6)  # it did stop early
    # Both modes stop at the same iteration: the same plan.
    assert torch.allclose(exp_optimal_transport(scores, bin_, 1000, tol=tol),
                          log_optimal_transport(scores, bin_, 1000, tol=tol), atol=1e-3)


def test_exp_sinkhorn_degenerate_inputs_fall_back():
    bin_ = torch.tensor(1.0)
    for shape in [(1, 0, 5), (1, 4, 0)]:
        s = torch.randn(*shape)
        assert torch.equal(exp_optimal_transport(s, bin_, 10), log_optimal_transport(s, bin_, 10))
    s = torch.randn(2, 5, 6)
    m0 = torch.tensor([[True] * 5, [False] * 5])  # second pair: empty image 0
    assert torch.equal(exp_optimal_transport(s, bin_, 10, m0), log_optimal_transport(s, bin_, 10, m0))


def test_inference_dtype_validated_and_bf16_runs(pair_factory):
    with pytest.raises(ValueError):
        SAM(**SMALL, inference_dtype="int8")
    with pytest.raises(ValueError):
        SAM(**SMALL, sinkhorn_mode="fast")
    model = structured_model(inference_dtype="bfloat16")
    data, _, _ = pair_factory(M=40, dim=32)
    with torch.inference_mode():
        out = model(data)
        ref = reference_of(model)(data)
    assert out["log_assignment"].dtype == torch.float32
    agree = (out["matches0"] == ref["matches0"]).float().mean()
    assert agree > 0.9


def _loss_and_grads(model, data, gt, seed=3):
    model.zero_grad()
    torch.manual_seed(seed)  # the same Gumbel noise for both paths
    loss = model.loss(model(data), gt)["total"].mean()
    loss.backward()
    return loss.item(), torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])


def _batch_and_gt(pair_factory):
    """A padded, masked batch of two pairs (40 and 31 keypoints) and its ground truth, padding ignored (-2)."""
    pairs = [pair_factory(M=m, dim=32, seed=s) for m, s in ((40, 0), (31, 1))]
    data = padded_batch([p[0] for p in pairs])
    M = data["image0"]["keypoints"].shape[1]
    pad = lambda t: torch.cat([t, t.new_full((M - t.shape[0],), -2)])  # noqa: E731
    gt = {"gt_matches0": torch.stack([pad(p[1][0]) for p in pairs]), "gt_matches1": torch.stack([pad(p[2][0]) for p in pairs])}
    return data, gt


@pytest.mark.parametrize("reference", [("train_sinkhorn_mode", "log"), ("train_cross_attention", "shared")])
@pytest.mark.parametrize("alpha", [30.0, 400.0])  # 400: a calibrated nn_init, most exp() arguments underflow
def test_training_fast_paths_give_the_reference_gradients(pair_factory, alpha, reference):
    """Each of training's fast paths (the defaults) against its reference -- exp-domain against log-space Sinkhorn,
    flash against shared-S cross-attention: the same loss and the same gradient vector within 1e-5 relative
    (fp32 summation order gives 1-4e-6 here; a 1 % change of one cross-attention softmax's temperature 2-4e-5),
    on a padded, masked batch."""
    key, value = reference
    fast = structured_model(alpha_init=alpha).train()
    assert fast.conf[key] != value
    ref = copy.deepcopy(fast)
    ref.conf = {**fast.conf, key: value}
    data, gt = _batch_and_gt(pair_factory)
    loss_f, grad_f = _loss_and_grads(fast, data, gt)
    loss_r, grad_r = _loss_and_grads(ref, data, gt)
    assert abs(loss_f - loss_r) <= 1e-5 * abs(loss_r), (loss_f, loss_r)
    assert (grad_f - grad_r).norm() <= 1e-5 * grad_r.norm(), ((grad_f - grad_r).norm(), grad_r.norm())


def test_auto_dtype_resolves_by_hardware(monkeypatch):
    from sam import precision

    monkeypatch.delenv(precision.AUTO_DTYPE_ENV, raising=False)
    monkeypatch.setattr(precision, "cpu_has_fast_bf16", lambda: True)
    assert precision.autocast_dtype("auto", "cpu") == torch.bfloat16
    monkeypatch.setattr(precision, "cpu_has_fast_bf16", lambda: False)
    assert precision.autocast_dtype("auto", "cpu") == torch.float32
    assert precision.autocast_dtype("float32", "cpu") == torch.float32
    assert precision.autocast_dtype(True, "cpu") == torch.bfloat16
    with pytest.raises(ValueError):
        precision.autocast_dtype("int8", "cpu")


def test_auto_dtype_follows_the_environment_override(monkeypatch):
    """$SAM_AUTO_DTYPE=float32 runs the reference path on a bf16 machine (CI reruns the shipped-weights tests so);
    an explicit dtype is never overridden, and a wrong value is a clear error."""
    from sam import precision

    monkeypatch.setattr(precision, "cpu_has_fast_bf16", lambda: True)
    monkeypatch.setenv(precision.AUTO_DTYPE_ENV, "float32")
    assert precision.autocast_dtype("auto", "cpu") == torch.float32
    assert precision.autocast_dtype("bfloat16", "cpu") == torch.bfloat16
    monkeypatch.setenv(precision.AUTO_DTYPE_ENV, "fp8")
    with pytest.raises(ValueError, match="SAM_AUTO_DTYPE must be one of"):
        precision.autocast_dtype("auto", "cpu")


def test_shared_exp_limit_follows_the_l2_cache(tmp_path):
    """The cross-attention branch limit scales with the per-core L2 that Linux reports; unknown: the 7M measured on
    the 2 MiB machine. On a 512 KiB L2 the 512-keypoint problem (4 heads x 514^2) still takes the shared exp and
    the 1024-keypoint one flash attention."""
    size = tmp_path / "size"
    for text, mib in (("2048K", 2.0), ("512K", 0.5), ("1M", 1.0)):
        size.write_text(text + "\n")
        assert attention.l2_cache_mib(str(size)) == mib
    assert attention.l2_cache_mib(str(tmp_path / "missing")) is None
    assert attention.shared_exp_max_elements(None) == attention.shared_exp_max_elements(2.0) == 7_000_000
    small = attention.shared_exp_max_elements(0.5)
    assert 4 * 514 ** 2 <= small < 4 * 1026 ** 2


def test_training_under_bf16_autocast_runs_the_network_in_bf16(pair_factory):
    """train.bf16 (the trainer's autocast around the forward) reaches the network: its projections run in bf16,
    while the assignment stays fp32 and loss and gradients stay within bf16's rounding of fp32's. (The model's
    forward once switched autocast off outside inference, so train.bf16 silently trained in fp32.)"""
    model = structured_model(alpha_init=30.0).train()
    data, gt = _batch_and_gt(pair_factory)
    dtypes = []
    hook = model.layers[0].qkv.register_forward_hook(lambda mod, inp, out: dtypes.append(out.dtype))
    results = {}
    for bf16 in (False, True):
        dtypes.clear()
        model.zero_grad()
        torch.manual_seed(3)  # the same Gumbel noise
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            pred = model(data)
            loss = model.loss(pred, gt)["total"].mean()
        loss.backward()
        assert pred["log_assignment"].dtype == torch.float32 and loss.dtype == torch.float32
        assert set(dtypes) == {torch.bfloat16 if bf16 else torch.float32}
        results[bf16] = loss.item(), torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
    hook.remove()
    (loss32, grad32), (loss16, grad16) = results[False], results[True]
    assert abs(loss16 - loss32) <= 2e-2 * abs(loss32), (loss16, loss32)
    assert (grad16 - grad32).norm() <= 5e-2 * grad32.norm(), ((grad16 - grad32).norm(), grad32.norm())
    assert not torch.equal(grad16, grad32)  # bf16 really ran


def test_training_attention_under_bf16_autocast_is_fp32_attention():
    """In CPU training under bf16 autocast, attention is torch's fp32 kernel on the bf16 inputs (its bf16 backward
    is slower there): output and input gradients are exactly fp32's, rounded to bf16."""
    torch.manual_seed(0)
    q, k, v = (torch.randn(2, 4, 37, 16).bfloat16().requires_grad_() for _ in range(3))
    mask = torch.arange(37)[None, None, None, :] < torch.tensor([37, 30])[:, None, None, None]
    grad_out = torch.randn(2, 4, 37, 16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = attention.sdpa(q, k, v, attn_mask=mask)
    out.backward(grad_out.bfloat16())
    ref_in = [t.detach().float().requires_grad_() for t in (q, k, v)]
    ref = torch.nn.functional.scaled_dot_product_attention(*ref_in, attn_mask=mask)
    ref.backward(grad_out.bfloat16().float())
    assert out.dtype == torch.bfloat16 and torch.equal(out, ref.bfloat16())
    for t, r in zip((q, k, v), ref_in):
        assert torch.equal(t.grad, r.grad.bfloat16())


def test_bf16_inference_cross_attention_takes_the_fused_kernel(monkeypatch):
    """At inference the shared-exp branch serves fp32 only; in bf16 the fused kernel is faster at every size, so a
    small bf16 problem takes flash attention both ways (and a small fp32 one still the shared exp)."""
    torch.manual_seed(0)
    qkv = [torch.randn(1, 4, 50, 16) for _ in range(6)]
    calls = []
    shared = attention._shared_exp_cross_attention
    monkeypatch.setattr(attention, "_shared_exp_cross_attention", lambda *a: calls.append(a[0].dtype) or shared(*a))
    monkeypatch.setattr(attention, "SHARED_EXP_MAX_ELEMENTS", 10 ** 9)
    with torch.no_grad():
        out32 = attention.fast_cross_attention(*qkv)
        out16 = attention.fast_cross_attention(*(t.bfloat16() for t in qkv))
        flash16 = attention.flash_cross_attention(*(t.bfloat16() for t in qkv))
    assert calls == [torch.float32]
    assert all(torch.equal(a, b) for a, b in zip(out16, flash16))
    assert all(torch.allclose(a.float(), b, atol=3e-2) for a, b in zip(out16, out32))
