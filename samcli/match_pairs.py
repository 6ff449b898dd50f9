"""`samcli match-pairs PAIRS.txt --image-dir DIR --features features.h5 --matches matches.h5`: hloc files."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from sam.defaults import DEFAULT_MAX_KEYPOINTS

from .common import DETECTION_THRESHOLD_HELP, RESIZE_HELP, console, labelled, progress_bar, user_errors
from .match import RUNTIME_HELP, prepare_runtime
from .reconstruct import RAY_HELP, RAY_THREADS_HELP, RAY_WORKERS_HELP


@user_errors
def match_pairs(
    pairs: Path = typer.Argument(..., help="Pairs file: one 'name0 name1' per line ('#' comments, extra columns ignored)."),
    image_dir: Path = typer.Option(..., "--image-dir", help="Folder the image names are relative to."),
    features: Path = typer.Option(..., "--features", help="hloc features.h5 (reused and extended if it exists)."),
    matches: Path = typer.Option(..., "--matches", help="hloc matches.h5 (pairs already there are skipped)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights: a .safetensors file or a shipped model's name, sam_aliked (the default) or sam_sift."),
    max_keypoints: int = typer.Option(DEFAULT_MAX_KEYPOINTS, "--max-keypoints", min=1),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", min=1,
                                             help="Pairs per model call, padded with masks (default: 1 on CPU, 8 on CUDA)."),
    resize: Optional[int] = typer.Option(None, "--resize", min=0, help=RESIZE_HELP),
    threshold: Optional[float] = typer.Option(None, "--threshold", min=0.0, max=1.0, help="Match threshold θ."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights", help="superpoint_v1.pth, for SuperPoint models."),
    detection_threshold: Optional[float] = typer.Option(None, "--detection-threshold", min=0.0, help=DETECTION_THRESHOLD_HELP),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
    dtype: Optional[str] = typer.Option(None, "--dtype", help="SAM's network dtype: auto (default: bf16 where the CPU has AMX/AVX512-BF16) | float32 (the reference)."),
    runtime: str = typer.Option("torch", "--runtime", help=RUNTIME_HELP),
    ray: Optional[str] = typer.Option(None, "--ray", help=RAY_HELP),
    ray_workers: Optional[int] = typer.Option(None, "--ray-workers", min=1, help=RAY_WORKERS_HELP),
    ray_threads: int = typer.Option(1, "--ray-threads", min=1, help=RAY_THREADS_HELP),
):
    """Match every pair of a pairs file into hloc's features.h5 / matches.h5 (resumable)."""
    import torch

    from sam.match_pairs import match_pairs as run

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise ValueError(f"--device must be auto, cpu or cuda, not '{device}'")
    built = None
    if runtime != "torch":  # SAM on onnxruntime (sam.onnx.runtime): this process builds the matcher, exported once
        from sam.matching import Matcher

        prepare_runtime(runtime, weights)
        built = Matcher(weights, max_keypoints, threshold, superpoint_weights=str(superpoint_weights) if superpoint_weights else None,
                        device=device, dtype=dtype, runtime=runtime, detection_threshold=detection_threshold)
    with progress_bar(transient=False) as bar:
        tasks = {}

        def progress(stage: str, done: int, total: int):
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total, info="")
            bar.update(tasks[stage], completed=done)

        report = run(pairs, image_dir, features, matches, built, weights=weights, max_keypoints=max_keypoints,
                     batch_size=batch_size, resize=resize, threshold=threshold,
                     superpoint_weights=str(superpoint_weights) if superpoint_weights else None,
                     detection_threshold=detection_threshold, device=device,
                     progress=progress, dtype=dtype, ray=ray, ray_workers=ray_workers, ray_threads=ray_threads)
    for notice in report.notices:
        labelled("notice", notice)
    console.print(f"{report.pairs} pairs: {report.matched} matched, {report.inverted} from their reverse, "
                  f"{report.skipped} already in {matches}; features: {report.extracted} extracted, "
                  f"{report.reused_features} reused from {features}")
