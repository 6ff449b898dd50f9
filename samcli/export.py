"""`samcli export onnx --weights W --out sam.onnx [--features-out aliked.onnx]`: SAM (and its features) as ONNX."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import console, fail, labelled, user_errors

app = typer.Typer(help="Export SAM to other runtimes.", no_args_is_help=True)


def require_onnx_or_exit(*modules: str) -> None:
    """The ONNX packages, or one line 'error: ... not installed: pip install 'sam-matcher[onnx]'' and exit 1."""
    from sam.onnx.export import OnnxUnavailable, require_onnx

    try:
        require_onnx(*modules)
    except OnnxUnavailable as e:
        fail(str(e))

FEATURES_HELP = ("Also export the weights' feature extractor (aliked, or superpoint with --superpoint-weights) to this "
                 "ONNX file: gray image [1, 1, H, W] in [0, 1] -> keypoints, scores, descriptors as extract() gives "
                 "them. RootSIFT (sam_sift) is OpenCV's, not a network: no graph.")


@app.command("onnx")
@user_errors
def onnx(
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights: a .safetensors file or a shipped model's name, sam_aliked (the default) or sam_sift."),
    out: Path = typer.Option(..., "--out", help="The matcher's ONNX file (dynamic keypoint counts, batch 1, θ an input)."),
    features_out: Optional[Path] = typer.Option(None, "--features-out", help=FEATURES_HELP),
    max_keypoints: int = typer.Option(2048, "--max-keypoints", min=1, help="Keypoints of the exported extractor (its top-k / cap)."),
    detection_threshold: Optional[float] = typer.Option(None, "--detection-threshold", min=0.0, help="The exported extractor's score threshold (default: the extractor's)."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights", help="superpoint_v1.pth, for SuperPoint weights."),
    sinkhorn_iterations: Optional[int] = typer.Option(None, "--sinkhorn-iterations", min=1, help="Baked into the graph (default: the weights')."),
):
    """The matcher graph with Sinkhorn, mutual check, θ and point pruning inside; config, features and the weights'
    SHA-256 in the metadata (sam.config, sam.features, sam.weights_sha256)."""
    from sam.io.weights import weights_path
    from sam.onnx.export import export_sam

    require_onnx_or_exit("onnx", "onnxscript")
    if out.suffix.lower() != ".onnx":
        raise ValueError(f"--out must end in .onnx, not '{out.suffix}'")
    if features_out is not None and features_out.suffix.lower() != ".onnx":
        raise ValueError(f"--features-out must end in .onnx, not '{features_out.suffix}'")
    say = lambda text: labelled("export", text, "dim", highlight=False)  # noqa: E731
    source = weights_path(weights)
    features = None
    if features_out is not None:  # refuse impossible feature exports before the long matcher export
        from sam.io.weights import read_weights
        from sam.model.pretrained import decode_meta
        from sam.onnx.features import check_exportable

        features = decode_meta(read_weights(source)[1]).get("features", "rootsift")
        check_exportable(features, superpoint_weights)
    result = export_sam(source, out, sinkhorn_iterations=sinkhorn_iterations, progress=say)
    console.print(f"SAM -> {out} ({result['seconds']:.0f} s; {result['metadata']['sam.point_pruning']})")
    if features_out is not None:
        from sam.onnx.features import export_features

        res = export_features(features, features_out, max_keypoints=max_keypoints,
                              detection_threshold=detection_threshold, superpoint_weights=superpoint_weights,
                              progress=say)
        console.print(f"{features} -> {features_out} ({res['seconds']:.0f} s)")
