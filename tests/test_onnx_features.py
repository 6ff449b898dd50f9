"""The feature extractors as graphs (sam.onnx.features): the graph-friendly functions against the eager extractor
(same keypoints, scores and descriptors, exactly), the candidate selection against the reference's, and (slow: the
export takes minutes on 2 cores) ALIKED exported and run on onnxruntime against extract()."""
import cv2
import numpy as np
import pytest
import torch

from eval_fixtures import ASSETS

from sam.features.aliked import ALIKEDExtractor, reference_candidates
from sam.onnx import features as fx


def graf(size=(320, 256)):
    return cv2.resize(cv2.imread(str(ASSETS / "graf1.png"), cv2.IMREAD_GRAYSCALE), size, interpolation=cv2.INTER_AREA)


def as_input(gray):
    return torch.from_numpy(gray).float()[None, None] / 255.0


@pytest.mark.parametrize("threshold", [0.2, 0.0])  # threshold mode (the default) and top-k
def test_aliked_graph_equals_extract(threshold):
    ex = ALIKEDExtractor(300, detection_threshold=threshold)
    gray = graf()
    ref = ex.extract(gray)
    with torch.inference_mode():
        k, s, d = fx.AlikedGraph(ex)(as_input(gray))
    assert len(ref) > 50
    assert np.array_equal(k.numpy(), ref.keypoints) and np.array_equal(s.numpy(), ref.scores)
    assert np.array_equal(d.numpy(), ref.descriptors)


def test_aliked_candidates_are_the_references():
    g = torch.Generator().manual_seed(0)
    score_map = torch.rand(1, 1, 40, 50, generator=g) ** 4
    for top_k, th, limit in [(30, 0.2, 100), (-1, 0.5, 1000), (-1, 0.5, 7), (-1, 2.0, 1000), (-1, 0.0, 50)]:
        ref = reference_candidates(score_map, 2, top_k, th, limit)
        out = fx.aliked_candidates(score_map, 2, top_k, th, limit)
        assert sorted(ref.tolist()) == sorted(out.tolist()), (top_k, th, limit)  # 2.0: the fallback to the mean


def test_capped_top_and_descending():
    s = torch.tensor([0.5, 0.9, 0.1, 0.9, 0.3])
    assert fx.capped_top(s, 3).tolist() == [1, 3, 0]
    assert fx.capped_top(s, 9).tolist() == [1, 3, 0, 4, 2]
    assert fx.capped_top(s[:0], 4).tolist() == []
    assert fx.descending(s).tolist() == torch.argsort(s, descending=True, stable=True).tolist()


def test_superpoint_graph_equals_extract(tmp_path):
    from sam.features.superpoint import SuperPointExtractor, SuperPointNet

    torch.manual_seed(0)
    torch.save(SuperPointNet().state_dict(), tmp_path / "sp.pth")  # random weights: the pipeline, not the quality
    ex = SuperPointExtractor(tmp_path / "sp.pth", max_keypoints=200)
    gray = graf()
    ref = ex.extract(gray)
    with torch.inference_mode():
        k, s, d = fx.SuperPointGraph(ex)(as_input(gray))
    assert len(ref) == 200
    assert np.array_equal(np.sort(s.numpy()), np.sort(ref.scores))
    order = np.lexsort(ref.keypoints.T)
    mine = np.lexsort(k.numpy().T)
    assert np.array_equal(k.numpy()[mine], ref.keypoints[order])
    assert np.allclose(d.numpy()[mine], ref.descriptors[order], atol=1e-6)


def test_features_without_a_graph_are_refused_in_one_line():
    with pytest.raises(ValueError, match="no ONNX graph"):
        fx.check_exportable("rootsift")
    with pytest.raises(ValueError, match="--superpoint-weights"):
        fx.check_exportable("superpoint")


@pytest.mark.slow
def test_aliked_on_onnxruntime_equals_extract(tmp_path):
    """Same keypoints (< 1e-3 px), scores and descriptors as extract() at two image sizes; the order may swap keypoints
    whose scores differ by float rounding (measured: 0.8 % of positions on graf)."""
    pytest.importorskip("onnxruntime")
    import onnxruntime as ort

    fx.export_features("aliked", tmp_path / "aliked.onnx", max_keypoints=512)
    sess = ort.InferenceSession(str(tmp_path / "aliked.onnx"), providers=["CPUExecutionProvider"])
    ex = ALIKEDExtractor(512)
    for size in ((320, 256), (480, 400)):
        gray = graf(size)
        ref = ex.extract(gray)
        k, s, d = sess.run(None, {"image": (gray.astype(np.float32) / 255)[None, None]})
        assert k.shape == ref.keypoints.shape
        dist = np.linalg.norm(k[:, None] - ref.keypoints[None], axis=-1)
        j = dist.argmin(1)
        assert dist.min(1).max() < 1e-3 and len(set(j.tolist())) == len(j)
        assert np.abs(d - ref.descriptors[j]).max() < 1e-4 and np.abs(s - ref.scores[j]).max() < 1e-4
