"""`samcli bench`: SAM vs a SuperGlue-style reference: time, FLOP/s, peak memory, batching, end to end."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import console, labelled, user_errors


def _int_list(text: str, what: str) -> list[int]:
    try:
        values = [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise ValueError(f"{what} must be comma-separated integers, not '{text}'") from None
    if not values or min(values) < 1:
        raise ValueError(f"{what} must be positive integers, not '{text}'")
    return values


@user_errors
def bench(
    keypoints: str = typer.Option("512,1024,2048,4096", "--keypoints", "-k", help="Keypoint counts per image, comma-separated."),
    matchers: str = typer.Option("sam,superglue", "--matchers", help="Comma-separated: sam (dtype auto), sam_fp32, superglue (the in-project reference), sam_ref (SAM on its reference code path), lightglue (pretrained, adaptive), lightglue_full."),
    inputs: str = typer.Option("structured", "--inputs", help="structured (synthetic pairs) | graf (the same ALIKED keypoints of graf1/graf3 for SAM and LightGlue)."),
    repeats: int = typer.Option(5, "--repeats", "-r", min=1, help="Timed forward passes per size (median reported)."),
    warmup: int = typer.Option(1, "--warmup", min=0, help="Untimed passes first."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch threads (default: torch's, all cores)."),
    batch: int = typer.Option(8, "--batch", min=0, help="Pairs for batched vs sequential (0 or 1: skip)."),
    batch_keypoints: int = typer.Option(512, "--batch-keypoints", min=1),
    e2e_keypoints: int = typer.Option(2048, "--e2e-keypoints", min=0, help="SIFT keypoints for end to end (0: skip)."),
    flops: bool = typer.Option(True, "--flops/--no-flops", help="Count FLOPs (one extra forward per size)."),
    sinkhorn: bool = typer.Option(True, "--sinkhorn/--no-sinkhorn", help="Sinkhorn alone: log-space reference vs exp path."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Time these SAM weights (a .safetensors file or a shipped model's name) instead of the random paper-config SAM."),
    runtime: str = typer.Option("torch", "--runtime", help="Comma-separated: torch (SAM's PyTorch rows of --matchers) | onnx (adds SAM on onnxruntime, fp32 and int8 dynamic quantization, with their agreement with PyTorch fp32; needs pip install 'sam-matcher\\[onnx]')."),
    onnx_profile: bool = typer.Option(False, "--onnx-profile", help="With --runtime onnx: onnxruntime's profiler, the op types that take the time."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the full report as JSON."),
    markdown: Optional[Path] = typer.Option(None, "--markdown", help="Write the tables as Markdown."),
):
    """Median ms, FLOP/s vs this machine's GEMM, peak memory per keypoint count; Sinkhorn alone; batched
    vs sequential; SIFT + SAM end to end. Random weights unless --weights; each size in a fresh subprocess."""
    import json

    from sam.eval.bench import format_report, run_bench
    from sam.io.atomic import write_text_atomic

    sizes = _int_list(keypoints, "--keypoints")
    if "onnx" in runtime.split(","):
        from .export import require_onnx_or_exit

        require_onnx_or_exit("onnxruntime", "onnx", "onnxscript")
    names = [m for m in matchers.replace(" ", "").split(",") if m]
    report = run_bench(sizes, names, repeats=repeats, warmup=warmup, threads=threads, batch=batch,
                       batch_keypoints=batch_keypoints, e2e_keypoints=e2e_keypoints or None, flops=flops,
                       sinkhorn=sinkhorn, weights=weights, inputs=inputs, onnx_profile=onnx_profile,
                       runtimes=[r for r in runtime.replace(" ", "").split(",") if r],
                       progress=lambda text: labelled("bench", text, "dim", highlight=False))
    text = format_report(report)
    console.print(text, highlight=False, soft_wrap=True)
    if out:
        write_text_atomic(out, json.dumps(report, indent=2))
    if markdown:
        write_text_atomic(markdown, text + "\n")
