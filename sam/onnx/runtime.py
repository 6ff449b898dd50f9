"""SAM on onnxruntime (`--runtime onnx`): the exported graph (sam.onnx.export), made once per weights file into a
cache and run with the interface of the PyTorch model, so that sam.matching.Matcher, match-pairs and the benchmark
use it unchanged.

Cache: $SAM_ONNX_CACHE, else $XDG_CACHE_HOME/sam/onnx, else ~/.cache/sam/onnx; one file per weights' SHA-256, graph
version and Sinkhorn iteration count (`<sha256>-g<version>-it<iterations>.onnx`), written atomically (a killed export
leaves nothing). The graph takes θ as an input, so a threshold never needs another export.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .export import GRAPH_VERSION, ONNX_INSTALL_HINT, METADATA_PREFIX, require_onnx

RUNTIMES = ("torch", "onnx")
PROVIDERS = ["CPUExecutionProvider"]


def check_runtime(runtime: str) -> str:
    """`runtime` itself, or ValueError (one line); ImportError with the install line when onnx is asked for and
    onnxruntime is missing."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime must be one of {', '.join(RUNTIMES)}, not '{runtime}'")
    if runtime == "onnx":
        require_onnx("onnxruntime")
    return runtime


def cache_dir() -> Path:
    if os.environ.get("SAM_ONNX_CACHE"):
        return Path(os.environ["SAM_ONNX_CACHE"])
    base = Path(os.environ["XDG_CACHE_HOME"]) if os.environ.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "sam" / "onnx"


def cached_path(weights, sinkhorn_iterations: int | None = None) -> Path:
    """Where the cache keeps the export of `weights` (a safetensors path) at `sinkhorn_iterations` (default: the
    weights')."""
    from ..io.weights import file_sha256, read_weights

    weights = Path(weights)
    if sinkhorn_iterations is None:
        sinkhorn_iterations = int(json.loads(read_weights(weights)[1]["config"]).get("sinkhorn_iterations", 100))
    return cache_dir() / f"{file_sha256(weights)}-g{GRAPH_VERSION}-it{int(sinkhorn_iterations)}.onnx"


def cached_model(weights, sinkhorn_iterations: int | None = None, progress=None) -> Path:
    """The ONNX file of `weights` (a safetensors path), exported into the cache on first use."""
    path = cached_path(weights, sinkhorn_iterations)
    if not path.is_file():
        require_onnx("onnx", "onnxscript")
        from .export import export_sam

        export_sam(weights, path, sinkhorn_iterations=sinkhorn_iterations, progress=progress)
    return path


def quantized_model(path) -> Path:
    """The int8 dynamic quantization (onnxruntime.quantization.quantize_dynamic: weights of MatMul / Gemm int8,
    activations quantized per call) of the ONNX file `path`, made once next to it (`<stem>-int8.onnx`)."""
    from ..io.atomic import atomic_output

    require_onnx("onnxruntime", "onnx")
    path = Path(path)
    out = path.with_name(path.stem + "-int8.onnx")
    if not out.is_file():
        from onnxruntime.quantization import QuantType, quantize_dynamic

        with atomic_output(out) as tmp:
            quantize_dynamic(str(path), str(tmp), weight_type=QuantType.QInt8)
    return out


def session(path, threads: int | None = None, profile: str | None = None, optimized_path: str | None = None):
    """An onnxruntime CPU session of `path` (all graph optimisations; `threads` intra-op threads, default
    onnxruntime's; `profile`: a file prefix for onnxruntime's profiler)."""
    require_onnx("onnxruntime")
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
    if profile:
        options.enable_profiling = True
        options.profile_file_prefix = profile
    if optimized_path:
        options.optimized_model_filepath = optimized_path
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), options, providers=PROVIDERS)


class OnnxSAM:
    """An exported SAM on onnxruntime with the PyTorch model's interface where the project calls it:
    `conf` (the model config, match_threshold as this matcher uses it) and `model(data)` on the dict input of
    SAM.forward (a padded batch with masks too: each pair runs on its real keypoints), returning matches0/1,
    matching_scores0/1, groups0/1 as torch tensors. `match(pair arrays)` is the numpy call, no torch needed."""

    def __init__(self, path, match_threshold: float | None = None, threads: int | None = None):
        self.path = Path(path)
        self.session = session(self.path, threads)
        meta = self.session.get_modelmeta().custom_metadata_map
        if METADATA_PREFIX + "config" not in meta:
            raise ValueError(f"{self.path} is no SAM ONNX model (no {METADATA_PREFIX}config metadata)")
        self.metadata = {k[len(METADATA_PREFIX):]: v for k, v in meta.items() if k.startswith(METADATA_PREFIX)}
        self.conf = json.loads(self.metadata["config"])
        if match_threshold is not None:
            self.conf["match_threshold"] = float(match_threshold)
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]

    def match(self, arrays: dict, match_threshold: float | None = None) -> dict:
        """One pair: `arrays` with keypoints0 [1, M, 2], descriptors0 [1, M, D], scores0 [1, M], image_size0 [1, 2]
        (and scales0 / oris0 for scale_ori weights), the same of image 1 (float32) -> outputs as numpy arrays."""
        theta = self.conf["match_threshold"] if match_threshold is None else match_threshold
        feed = {n: np.ascontiguousarray(arrays[n], np.float32) for n in self.input_names if n != "match_threshold"}
        feed["match_threshold"] = np.asarray(theta, np.float32)
        return dict(zip(self.output_names, self.session.run(self.output_names, feed)))

    def __call__(self, data: dict, match_threshold: float | None = None) -> dict:
        import torch

        im0, im1 = data["image0"], data["image1"]
        B, M, N = im0["keypoints"].shape[0], im0["keypoints"].shape[1], im1["keypoints"].shape[1]
        if self.conf["scale_ori"] and (im0.get("scales") is None or im1.get("scales") is None):
            raise ValueError("these weights take keypoint scales and orientations (model.scale_ori: SIFT's) and the "
                             "features have none")
        out = {"matches0": np.full((B, M), -1, np.int64), "matches1": np.full((B, N), -1, np.int64),
               "matching_scores0": np.zeros((B, M), np.float32), "matching_scores1": np.zeros((B, N), np.float32),
               "groups0": np.zeros((B, M), np.int64), "groups1": np.zeros((B, N), np.int64)}
        for b in range(B):
            rows = [np.nonzero(im["mask"][b].cpu().numpy())[0] if im.get("mask") is not None else np.arange(n)
                    for im, n in ((im0, M), (im1, N))]
            arrays = {}
            for i, (im, idx) in enumerate(zip((im0, im1), rows)):
                arrays[f"keypoints{i}"] = im["keypoints"][b, idx].float().cpu().numpy()[None]
                arrays[f"descriptors{i}"] = im["descriptors"][b, idx].float().cpu().numpy()[None]
                scores = im.get("scores")
                arrays[f"scores{i}"] = (np.ones((1, len(idx)), np.float32) if scores is None
                                        else scores[b, idx].float().cpu().numpy()[None])
                size = im.get("image_size")
                if size is None:  # SAM's rule: the keypoints' bounding box
                    k = arrays[f"keypoints{i}"][0]
                    arrays[f"image_size{i}"] = (np.maximum(k.max(0) + 1, 1) if len(k) else np.ones(2, np.float32))[None]
                else:
                    arrays[f"image_size{i}"] = size[b:b + 1].float().cpu().numpy()
                if self.conf["scale_ori"]:
                    arrays[f"scales{i}"] = im["scales"][b, idx].float().cpu().numpy()[None]
                    arrays[f"oris{i}"] = im["oris"][b, idx].float().cpu().numpy()[None]
            res = self.match(arrays, match_threshold)
            r0, r1 = rows
            m0, m1 = res["matches0"][0], res["matches1"][0]
            out["matches0"][b, r0] = np.where(m0 >= 0, r1[np.clip(m0, 0, None)] if len(r1) else -1, -1)
            out["matches1"][b, r1] = np.where(m1 >= 0, r0[np.clip(m1, 0, None)] if len(r0) else -1, -1)
            out["matching_scores0"][b, r0], out["matching_scores1"][b, r1] = res["matching_scores0"][0], res["matching_scores1"][0]
            out["groups0"][b, r0], out["groups1"][b, r1] = res["groups0"][0], res["groups1"][0]
        return {k: torch.from_numpy(v) for k, v in out.items()}


def load_onnx_sam(weights, match_threshold=None, sinkhorn_iterations=None, dtype=None, device="cpu",
                  threads: int | None = None, progress=None):
    """(OnnxSAM, decoded weights metadata) for sam.matching.Matcher(runtime="onnx"): the cached export of
    `weights` (made on first use). ValueError (one line) for settings this runtime does not take."""
    from ..io.weights import read_weights
    from ..model.pretrained import decode_meta

    check_runtime("onnx")
    if dtype not in (None, "auto", "float32"):
        raise ValueError(f"--runtime onnx runs float32: --dtype {dtype} is for --runtime torch")
    if str(device) != "cpu":
        raise ValueError(f"--runtime onnx runs on the CPU (onnxruntime's CPU provider), not on '{device}'")
    meta = decode_meta(read_weights(weights)[1])
    meta.setdefault("features", "rootsift")
    path = cached_model(weights, sinkhorn_iterations, progress)
    return OnnxSAM(path, match_threshold, threads), meta


__all__ = ["RUNTIMES", "OnnxSAM", "cache_dir", "cached_model", "cached_path", "quantized_model", "check_runtime", "load_onnx_sam", "session",
           "ONNX_INSTALL_HINT"]
