"""SuperPoint: MagicLeap state-dict layout, extraction contract (K keypoints, NMS, borders, 256-d unit
descriptors), padding via describe(), and clear errors for wrong or corrupt weights."""
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from sam.features import build_extractor
from sam.features.superpoint import SuperPointExtractor, SuperPointNet, dense_scores, simple_nms

ASSETS = Path(__file__).resolve().parents[1] / "assets"

# MagicLeap superpoint_v1.pth: 12 conv layers, weight + bias each.
MAGICLEAP_SHAPES = {
    "conv1a": (64, 1, 3, 3), "conv1b": (64, 64, 3, 3), "conv2a": (64, 64, 3, 3), "conv2b": (64, 64, 3, 3),
    "conv3a": (128, 64, 3, 3), "conv3b": (128, 128, 3, 3), "conv4a": (128, 128, 3, 3), "conv4b": (128, 128, 3, 3),
    "convPa": (256, 128, 3, 3), "convPb": (65, 256, 1, 1), "convDa": (256, 128, 3, 3), "convDb": (256, 256, 1, 1),
}


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sp") / "superpoint_v1.pth"
    torch.save(SuperPointNet().state_dict(), path)
    return path


@pytest.fixture(scope="module")
def graf1():
    return cv2.imread(str(ASSETS / "graf1.png"), cv2.IMREAD_GRAYSCALE)


def test_state_dict_layout():
    state = SuperPointNet().state_dict()
    expected = {f"{k}.{p}": (s if p == "weight" else s[:1]) for k, s in MAGICLEAP_SHAPES.items() for p in ("weight", "bias")}
    assert {k: tuple(v.shape) for k, v in state.items()} == expected


def test_extract_k_keypoints(weights, graf1):
    K = 300
    ex = SuperPointExtractor(weights, max_keypoints=K)
    assert ex.descriptor_dim == 256 and ex.name == "superpoint"
    f = ex.extract(graf1)
    h, w = graf1.shape
    assert len(f) == K and f.keypoints.shape == (K, 2) and f.descriptors.shape == (K, 256)
    assert f.keypoints.dtype == np.float32 and f.descriptors.dtype == np.float32 and f.image_size == (w, h)
    np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1, atol=1e-5)
    assert np.all(np.diff(f.scores) <= 0) and f.scores.min() > ex.keypoint_threshold and f.scores.max() <= 1
    b = ex.remove_borders
    assert f.keypoints[:, 0].min() >= b and f.keypoints[:, 0].max() < w - b
    assert f.keypoints[:, 1].min() >= b and f.keypoints[:, 1].max() < h - b
    # NMS: no two keypoints within the suppression window
    d = np.abs(f.keypoints[:, None] - f.keypoints[None]).max(-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > ex.nms_radius
    # the K strongest: every selected score beats every NMS survivor left out
    with torch.no_grad():
        semi, _ = ex.net(torch.from_numpy(graf1).float()[None, None] / 255)
    dense = simple_nms(dense_scores(semi), ex.nms_radius)[0].numpy()
    inner = dense[b:dense.shape[0] - b, b:dense.shape[1] - b]
    assert np.sort(inner.ravel())[::-1][K - 1] == pytest.approx(f.scores[-1])
    # built by name as the CLI does
    assert len(build_extractor("superpoint", 50, str(weights)).extract(graf1)) == 50


def test_describe_matches_extract_and_pads(weights, graf1):
    ex = SuperPointExtractor(weights, max_keypoints=100)
    f = ex.extract(graf1)
    np.testing.assert_allclose(ex.describe(graf1, f.keypoints), f.descriptors, atol=1e-5)
    padded = ex.extract(graf1, pad_to=160, rng=np.random.default_rng(1))
    assert len(padded) == 160 and np.all(padded.scores[100:] == 0)
    np.testing.assert_allclose(padded.descriptors[:100], f.descriptors, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(padded.descriptors, axis=1), 1, atol=1e-5)
    # tiny or flat images give no keypoints rather than an error
    assert len(ex.extract(np.zeros((5, 5), np.uint8))) == 0
    assert ex.extract(np.zeros((64, 80), np.uint8)).descriptors.shape[1] == 256


def test_dense_scores_and_nms_on_known_maps():
    # one cell whose logit for position (row 2, col 5) dominates -> full-res peak at (y=2, x=5)
    semi = torch.full((1, 65, 2, 3), -10.0)
    semi[0, 2 * 8 + 5, 0, 0] = 10.0
    semi[0, 64] = 10.0  # dustbin wins elsewhere
    semi[0, 64, 0, 0] = -10.0
    prob = dense_scores(semi)
    assert prob.shape == (1, 16, 24)
    assert tuple(np.unravel_index(prob[0].argmax().item(), (16, 24))) == (2, 5)
    scores = torch.zeros(1, 20, 20)
    scores[0, 5, 5], scores[0, 6, 7], scores[0, 15, 15] = 0.9, 0.8, 0.7
    kept = simple_nms(scores, 4)[0]
    assert kept[5, 5] == 0.9 and kept[6, 7] == 0 and kept[15, 15] == 0.7


def test_bad_weights(tmp_path, graf1):
    with pytest.raises(FileNotFoundError):
        SuperPointExtractor(tmp_path / "absent.pth")
    (tmp_path / "garbage.pth").write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(ValueError, match="not a readable PyTorch state dict"):
        SuperPointExtractor(tmp_path / "garbage.pth")
    good = SuperPointNet().state_dict()
    data = (tmp_path / "good.pth")
    torch.save(good, data)
    (tmp_path / "truncated.pth").write_bytes(data.read_bytes()[:5000])
    with pytest.raises(ValueError, match="not a readable PyTorch state dict"):
        SuperPointExtractor(tmp_path / "truncated.pth")
    torch.save({k: v for k, v in good.items() if not k.startswith("convDb")}, tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="missing convDb.bias, convDb.weight"):
        SuperPointExtractor(tmp_path / "missing.pth")
    torch.save({**good, "convPb.weight": torch.zeros(66, 256, 1, 1)}, tmp_path / "shape.pth")
    with pytest.raises(ValueError, match="convPb.weight"):
        SuperPointExtractor(tmp_path / "shape.pth")
    torch.save({f"backbone.{k}": v for k, v in good.items()}, tmp_path / "other.pth")
    with pytest.raises(ValueError, match="not a SuperPoint"):
        SuperPointExtractor(tmp_path / "other.pth")
    torch.save({"net": np.zeros(3)}, tmp_path / "pickle.pth")  # weights_only refuses arbitrary objects
    with pytest.raises(ValueError):
        SuperPointExtractor(tmp_path / "pickle.pth")
    with pytest.raises(ValueError, match="--superpoint-weights"):
        build_extractor("superpoint", 10, None)
    # wrapped checkpoints and DataParallel prefixes are accepted
    torch.save({"state_dict": {f"module.{k}": v for k, v in good.items()}}, tmp_path / "wrapped.pth")
    assert len(SuperPointExtractor(tmp_path / "wrapped.pth", 20).extract(graf1)) == 20
