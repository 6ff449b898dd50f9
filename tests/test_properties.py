"""Property tests of the model API (hypothesis): whatever the shapes, masks and values, SAM returns finite
numbers and well-formed matches, and training gives a finite loss and finite gradients.

Small configs and few examples, so the file runs in well under a minute on a free CPU."""
from __future__ import annotations

import pytest
import torch

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from sam import SAM  # noqa: E402

D = 16
SETTINGS = settings(max_examples=30, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
# inference paths and ablation switches that change the forward pass
CONFIGS = [{}, {"fast_inference": False}, {"sinkhorn_mode": "log"}, {"group_token": "random"},
           {"group_token": "learnable"}, {"hard_assignment": False}, {"group_score": False}, {"num_groups": 3}]
_MODELS: dict = {}


def model(index: int) -> SAM:
    if index not in _MODELS:
        torch.manual_seed(index)
        _MODELS[index] = SAM(input_dim=D, descriptor_dim=D, n_layers=1, num_heads=2, sinkhorn_iterations=15,
                             **CONFIGS[index])
    return _MODELS[index]


@st.composite
def image_side(draw, B: int):
    """One image of a batch: keypoints (maybe duplicated, maybe far outside the image), descriptors (random,
    all equal, zero or huge), scores, image size and an optional mask (maybe all False)."""
    M = draw(st.integers(0, 6))
    seed = draw(st.integers(0, 2**16))
    g = torch.Generator().manual_seed(seed)
    W, H = draw(st.floats(1, 4000)), draw(st.floats(1, 4000))
    spread = draw(st.sampled_from([1.0, 3.0]))  # 3: keypoints up to twice outside the image
    kpts = (torch.rand(B, M, 2, generator=g) * spread - (spread - 1) / 2) * torch.tensor([W, H])
    kind = draw(st.sampled_from(["random", "equal", "zero", "huge", "duplicate"]))
    desc = torch.nn.functional.normalize(torch.randn(B, M, D, generator=g), dim=-1)
    if kind == "equal":
        desc = torch.full((B, M, D), D**-0.5)
    elif kind == "zero":
        desc = torch.zeros(B, M, D)
    elif kind == "huge":
        desc = desc * 1e3
    elif kind == "duplicate" and M:
        kpts, desc = kpts[:, :1].expand(B, M, 2).clone(), desc[:, :1].expand(B, M, D).clone()
    side = {"keypoints": kpts, "descriptors": desc, "scores": torch.rand(B, M, generator=g),
            "image_size": torch.tensor([[W, H]] * B)}
    mask_kind = draw(st.sampled_from(["none", "random", "all_false"]))
    if mask_kind == "random":
        side["mask"] = torch.rand(B, M, generator=g) < 0.6
    elif mask_kind == "all_false":
        side["mask"] = torch.zeros(B, M, dtype=torch.bool)
    if draw(st.booleans()):
        del side["scores"]
    return side


@st.composite
def pairs(draw):
    B = draw(st.integers(1, 3))
    return draw(st.integers(0, len(CONFIGS) - 1)), {"image0": draw(image_side(B)), "image1": draw(image_side(B))}


def check_output(out: dict, data: dict):
    B, M = data["image0"]["keypoints"].shape[:2]
    N = data["image1"]["keypoints"].shape[1]
    for k, v in out.items():
        if torch.is_tensor(v) and v.is_floating_point():
            assert torch.isfinite(v).all(), f"{k} is not finite"
    m0, m1 = out["matches0"], out["matches1"]
    assert m0.shape == (B, M) and m1.shape == (B, N)
    assert out["log_assignment"].shape == (B, M + 1, N + 1)
    assert ((m0 >= -1) & (m0 < max(N, 1))).all() and ((m1 >= -1) & (m1 < max(M, 1))).all()
    for b in range(B):  # mutual: i -> j implies j -> i
        for i in torch.nonzero(m0[b] >= 0).flatten().tolist():
            assert m1[b, m0[b, i]] == i
    s0 = out["matching_scores0"]
    assert ((s0 >= 0) & (s0 <= 1 + 1e-5)).all()
    assert (s0[m0 < 0] == 0).all()
    for side, m in (("image0", m0), ("image1", m1)):
        mask = data[side].get("mask")
        if mask is not None:
            assert (m[~mask] == -1).all(), "a padded keypoint was matched"
    k = out["group_probs0"].shape[-1]
    assert ((out["groups0"] >= 0) & (out["groups0"] < k)).all()


@SETTINGS
@given(pairs())
def test_inference_is_finite_and_well_formed(case):
    index, data = case
    m = model(index).eval()
    with torch.inference_mode():
        out = m(data)
    check_output(out, data)


@SETTINGS
@given(pairs(), st.integers(0, 2**16))
def test_training_loss_and_gradients_are_finite(case, seed):
    index, data = case
    m = model(index).train()
    g = torch.Generator().manual_seed(seed)
    B, M = data["image0"]["keypoints"].shape[:2]
    N = data["image1"]["keypoints"].shape[1]
    # ground truth: a random partial injection, the rest unmatched (-1) or ignored (-2)
    gt0, gt1 = torch.full((B, M), -1), torch.full((B, N), -1)
    for b in range(B):
        n = int(torch.randint(0, min(M, N) + 1, (1,), generator=g))
        src, dst = torch.randperm(M, generator=g)[:n], torch.randperm(N, generator=g)[:n]
        gt0[b, src], gt1[b, dst] = dst, src
    gt0[torch.rand(B, M, generator=g) < 0.1] = -2
    for side, gt in (("image0", gt0), ("image1", gt1)):  # ground truth never points at padding
        if "mask" in data[side]:
            gt[~data[side]["mask"]] = -2
    m.zero_grad()
    out = m(data)
    check_output({k: v.detach() if torch.is_tensor(v) else v for k, v in out.items()}, data)
    loss = m.loss(out, {"gt_matches0": gt0, "gt_matches1": gt1})
    assert torch.isfinite(loss["total"]).all()
    loss["total"].sum().backward()
    for name, p in m.named_parameters():
        if p.grad is not None:
            assert torch.isfinite(p.grad).all(), f"gradient of {name} is not finite"


@pytest.mark.parametrize("M,N", [(0, 0), (0, 3), (1, 1), (1, 2), (2, 2), (2, 0)])
@pytest.mark.parametrize("kind", ["random", "duplicate", "equal"])
def test_few_keypoints_duplicates_equal_descriptors(M, N, kind):
    """The named corner cases, for the default inference path: finite, and nothing matched from nothing."""
    g = torch.Generator().manual_seed(M * 10 + N)

    def side(n):
        kpts = torch.rand(1, n, 2, generator=g) * 100
        desc = torch.nn.functional.normalize(torch.randn(1, n, D, generator=g), dim=-1)
        if kind == "duplicate" and n:
            kpts, desc = kpts[:, :1].expand(1, n, 2).clone(), desc[:, :1].expand(1, n, D).clone()
        if kind == "equal":
            desc = torch.full((1, n, D), D**-0.5)
        return {"keypoints": kpts, "descriptors": desc, "scores": torch.ones(1, n), "image_size": torch.tensor([[100.0, 80.0]])}

    data = {"image0": side(M), "image1": side(N)}
    m = model(0).eval()
    with torch.inference_mode():
        out = m(data)
    check_output(out, data)
    if M == 0 or N == 0:
        assert (out["matches0"] == -1).all() and (out["matches1"] == -1).all()
