"""Export SAM (and its feature extractors, sam.onnx.features) to ONNX with torch.onnx's dynamo exporter.

Why dynamo (`torch.onnx.export(..., dynamo=True)`, torch.export underneath) and not the TorchScript exporter: the
graph has data-dependent shapes (the points pruning keeps: NonZero + Gather) and symbolic keypoint counts M, N >= 0,
which torch.export carries as symbols through every op; the TorchScript exporter (deprecated in this torch) traced
the same module in a tenth of the time but wrote a graph onnxruntime refuses to load (a ReduceMax whose axis its own
shape inference dropped). The onnxscript optimizer is not run (`optimize=False`): on this 2-core machine it took
longer than the export itself and onnxruntime's own graph optimizations (constant folding, fusions) do that work
when a session is created.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from ..io.atomic import atomic_output
from ..io.weights import file_sha256, weights_path
from .graph import OUTPUTS, GraphSAM, input_names

GRAPH_VERSION = "1"  # bumped when GraphSAM changes what it computes: the cache key (sam.onnx.runtime) holds it
ONNX_INSTALL_HINT = "pip install 'sam-matcher[onnx]'"
METADATA_PREFIX = "sam."


class OnnxUnavailable(ImportError, RuntimeError):
    """The optional ONNX packages are missing (a RuntimeError too, so that the CLI prints it as one line)."""


def require_onnx(*modules: str) -> None:
    """OnnxUnavailable with one line saying how to install the ONNX extra, when one of `modules` is missing."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise OnnxUnavailable(f"{', '.join(missing)} not installed: {ONNX_INSTALL_HINT}")


def example_inputs(sam, M: int = 24, N: int = 20, seed: int = 0) -> tuple:
    """Inputs of GraphSAM's forward for an M x N pair (random keypoints in a 640 x 480 image)."""
    g = torch.Generator().manual_seed(seed)
    D = sam.conf["input_dim"]

    def image(n):
        desc = torch.nn.functional.normalize(torch.randn(1, n, D, generator=g), dim=-1)
        return [torch.rand(1, n, 2, generator=g) * torch.tensor([640.0, 480.0]), desc, torch.rand(1, n, generator=g),
                torch.tensor([[640.0, 480.0]])]

    args = image(M) + image(N) + [torch.tensor(float(sam.conf["match_threshold"]))]
    if sam.conf["scale_ori"]:
        args += [torch.rand(1, M, generator=g) * 8 + 1, torch.rand(1, M, generator=g) * 6.28,
                 torch.rand(1, N, generator=g) * 8 + 1, torch.rand(1, N, generator=g) * 6.28]
    return tuple(args)


def dynamic_shapes(names: list[str]) -> dict:
    M, N = torch.export.Dim("M", min=0), torch.export.Dim("N", min=0)
    return {n: (None if n.startswith("image_size") or n == "match_threshold" else {1: M if n.endswith("0") else N})
            for n in names}


def sam_metadata(sam, meta: dict, source, extra: dict | None = None) -> dict:
    """metadata_props of an exported SAM: sam.config (JSON), sam.features, sam.weights_sha256, ..."""
    pruning = sam.adaptive is not None and sam.conf["width_confidence"] > 0
    out = {
        "config": json.dumps(sam.conf, sort_keys=True),
        "features": str(meta.get("features", "rootsift")),
        "weights_sha256": file_sha256(source) if source is not None else "none",
        "weights_file": Path(source).name if source is not None else "none",
        "graph_version": GRAPH_VERSION,
        "inputs": ",".join(input_names(sam.conf)),
        "outputs": ",".join(OUTPUTS),
        "point_pruning": "in the graph (gather of the kept points)" if pruning else "off in these weights",
        "early_stopping": "in the graph (layers gated)" if sam.adaptive is not None and sam.conf["depth_confidence"] > 0
        else "off in these weights",
        "exporter": f"torch.onnx dynamo, torch {torch.__version__}",
    }
    out.update(extra or {})
    return {METADATA_PREFIX + k: str(v) for k, v in out.items()}


def read_metadata(path) -> dict:
    """The sam.* metadata_props of an ONNX file, prefix stripped."""
    require_onnx("onnx")
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key[len(METADATA_PREFIX):]: p.value for p in model.metadata_props if p.key.startswith(METADATA_PREFIX)}


def save_model(model_proto, path, metadata: dict) -> Path:
    """An onnx ModelProto with `metadata` added, written atomically as one file (weights inside)."""
    import onnx

    for k, v in metadata.items():
        entry = model_proto.metadata_props.add()
        entry.key, entry.value = k, v
    path = Path(path)
    with atomic_output(path) as tmp:
        onnx.save_model(model_proto, str(tmp), save_as_external_data=False)
    return path


def export_graph(module: torch.nn.Module, args: tuple, names: list[str], outputs, shapes: dict):
    """torch.onnx.export(dynamo=True) of `module` -> onnx ModelProto (not optimised, see the module docstring)."""
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(module, args, None, dynamo=True, dynamic_shapes=shapes, input_names=names,
                                    output_names=list(outputs), optimize=False, verbose=False)
    return program.model_proto


def export_sam(weights, out, sinkhorn_iterations: int | None = None, progress=None, model=None, meta=None) -> dict:
    """Export the SAM of `weights` (a .safetensors file or a shipped model's name; or an in-memory `model` with its
    `meta`) to the ONNX file `out`. -> {"path", "seconds", "metadata"}. ValueError (one line) for a model the graph
    cannot express (sam.onnx.graph.unsupported)."""
    require_onnx("onnx", "onnxscript")
    from ..model import load_sam

    say = progress or (lambda text: None)
    source = None
    if model is None:
        source = weights_path(weights)
        model, meta = load_sam(source, sinkhorn_iterations=sinkhorn_iterations, inference_dtype="float32")
    graph = GraphSAM(model)
    names = input_names(model.conf)
    t = time.perf_counter()
    say(f"exporting SAM ({model.conf['n_layers']} layers, {model.conf['sinkhorn_iterations']} Sinkhorn iterations)")
    proto = export_graph(graph, example_inputs(model), names, OUTPUTS, dynamic_shapes(names))
    metadata = sam_metadata(model, meta or {}, source)
    save_model(proto, out, metadata)
    return {"path": Path(out), "seconds": time.perf_counter() - t, "metadata": metadata}
