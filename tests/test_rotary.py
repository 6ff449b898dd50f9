"""`model.rotary`: LightGlue's rotary encoding of relative positions in self-attention (README "Attention that attends").
Its attention depends on position differences only, group tokens are not rotated, the fast inference path equals
the reference and training's gradients reach W_r."""
import copy

import torch

from test_fast_paths import assert_fast_equals_reference, structured_model

from sam.model.encoding import RotaryPositions, apply_rotary


def _rotated_dots(rope_module, q, k, pts):
    rope = rope_module(pts, extra_tokens=0)
    return apply_rotary(q, rope) @ apply_rotary(k, rope).transpose(-1, -2)


def test_rotary_attention_depends_only_on_relative_positions():
    torch.manual_seed(0)
    rope = RotaryPositions(head_dim=16, init_std=3.0)
    q, k = torch.randn(1, 2, 30, 16), torch.randn(1, 2, 30, 16)
    pts = torch.rand(1, 30, 2) * 2 - 1
    dots = _rotated_dots(rope, q, k, pts)
    shifted = _rotated_dots(rope, q, k, pts + torch.tensor([0.37, -0.81]))
    assert torch.allclose(dots, shifted, atol=1e-4)
    # not a no-op: other relative positions give other attention logits; rotation keeps norms
    scrambled = _rotated_dots(rope, q, k, pts[:, torch.randperm(30)])
    assert (dots - scrambled).abs().max() > 0.1
    assert torch.allclose(apply_rotary(q, rope(pts, 0)).norm(dim=-1), q.norm(dim=-1), atol=1e-5)


def test_group_tokens_are_not_rotated():
    torch.manual_seed(1)
    rope = RotaryPositions(head_dim=8, init_std=2.0)
    cos, sin = rope(torch.rand(3, 10, 2), extra_tokens=2)
    assert cos.shape == sin.shape == (3, 1, 12, 8)
    assert torch.equal(cos[:, :, 10:], torch.ones_like(cos[:, :, 10:]))
    assert torch.equal(sin[:, :, 10:], torch.zeros_like(sin[:, :, 10:]))
    assert sin[:, :, :10].abs().max() > 0.1


def test_rotary_model_fast_path_equals_reference(pair_factory):
    model = structured_model(rotary=True, rotary_init_std=3.0)
    batch, fast_out = assert_fast_equals_reference(model, pair_factory, [(60, 54), (41, 50)])
    # the switch changes the model: the same weights without the rotation give another assignment
    plain = copy.deepcopy(model)
    plain.rotary = None
    with torch.inference_mode():
        diff = (plain(batch)["log_assignment"] - fast_out["log_assignment"]).abs().max()
    assert diff > 1e-3


def test_training_gradients_reach_wr(pair_factory):
    model = structured_model(rotary=True, rotary_init_std=3.0).train()
    data, gt0, gt1 = pair_factory(B=2, M=30, N=30, dim=32, seed=3)
    out = model(data)
    model.loss(out, {"gt_matches0": gt0, "gt_matches1": gt1})["total"].mean().backward()
    assert model.rotary.Wr.weight.grad is not None and model.rotary.Wr.weight.grad.abs().sum() > 0
