"""`samcli reconstruct IMAGES OUT`: pairs -> features -> matches -> COLMAP database -> two-view geometry ->
incremental mapping -> OUT/sparse/0 and OUT/summary.json (sam.reconstruction)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from sam.defaults import DEFAULT_MAX_KEYPOINTS
from sam.pairs import DEFAULT_NUM_MATCHED, DEFAULT_WINDOW

from .common import RESIZE_HELP, console, err_console, progress_bar, user_errors
from .pairs import LOOP_HELP, MATCHED_HELP, MODE_HELP, WINDOW_HELP, stage_progress

RAY_HELP = ("Spread extraction and matching over Ray: local (a cluster on this machine), auto (the running "
            "cluster) or its address. Needs Ray: pip install ray (sam-matcher's 'distributed' extra).")
RAY_WORKERS_HELP = "Ray tasks at once (default: local, the CPU count / --ray-threads; a cluster, its CPUs / --ray-threads)."
RAY_THREADS_HELP = "torch threads of each Ray task (and the CPUs it asks Ray for)."


def resolve_device(device: str) -> str:
    import torch

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise ValueError(f"--device must be auto, cpu or cuda, not '{device}'")
    return device


@user_errors
def reconstruct(
    images: Path = typer.Argument(..., help="Folder of images (subfolders too)."),
    out: Path = typer.Argument(..., help="Output folder: pairs.txt, features.h5, matches.h5, database.db, sparse/0, summary.json."),
    pairs_mode: str = typer.Option("exhaustive", "--pairs-mode", help=MODE_HELP),
    window: int = typer.Option(DEFAULT_WINDOW, "--window", help=WINDOW_HELP),
    loop_closures: int = typer.Option(0, "--loop-closures", help=LOOP_HELP),
    num_matched: int = typer.Option(DEFAULT_NUM_MATCHED, "--num-matched", help=MATCHED_HELP),
    matcher: str = typer.Option("sam", "--matcher", help="sam (the shipped model, or --weights) | lightglue (pretrained, ALIKED) | nn-ratio (mutual NN + Lowe's ratio 0.8)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights: a .safetensors file or a shipped model's name, sam_aliked (the default) or sam_sift."),
    features: Optional[str] = typer.Option(None, "--features", help="Local features (default: what the matcher was trained on; nn-ratio: rootsift)."),
    max_keypoints: int = typer.Option(DEFAULT_MAX_KEYPOINTS, "--max-keypoints", min=1),
    resize: Optional[int] = typer.Option(None, "--resize", min=0, help=RESIZE_HELP),
    threshold: Optional[float] = typer.Option(None, "--threshold", min=0.0, max=1.0, help="Match threshold θ (SAM: default "
                                              "the weights' own; LightGlue: its filter threshold), as in match-pairs."),
    camera_mode: str = typer.Option("auto", "--camera-mode", help="COLMAP cameras: auto | single | per-folder | per-image."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", min=1, help="Pairs per model call (default: 1 on CPU, 8 on CUDA)."),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
    dtype: Optional[str] = typer.Option(None, "--dtype", help="SAM's network dtype: auto | float32 (the reference)."),
    ray: Optional[str] = typer.Option(None, "--ray", help=RAY_HELP),
    ray_workers: Optional[int] = typer.Option(None, "--ray-workers", min=1, help=RAY_WORKERS_HELP),
    ray_threads: int = typer.Option(1, "--ray-threads", min=1, help=RAY_THREADS_HELP),
    seed: int = typer.Option(0, "--seed", help="COLMAP's random seed (RANSAC, mapping)."),
    min_model_size: int = typer.Option(3, "--min-model-size", min=1, help="Registered images for a model to be kept."),
):
    """Reconstruct a folder of photos into a COLMAP model (resumable: a rerun skips finished stages)."""
    from sam.reconstruction import reconstruct as run

    device = resolve_device(device)
    with progress_bar(transient=True) as bar:
        summary = run(images, out, pairs_mode=pairs_mode, window=window, loop_closures=loop_closures,
                      num_matched=num_matched, matcher=matcher, weights=weights, features=features,
                      max_keypoints=max_keypoints, resize=resize, threshold=threshold, batch_size=batch_size,
                      camera_mode=camera_mode, device=device, dtype=dtype, ray=ray, ray_workers=ray_workers,
                      ray_threads=ray_threads, seed=seed, min_model_size=min_model_size, progress=stage_progress(bar),
                      log=lambda message: bar.console.print(message, highlight=False, soft_wrap=True))
    model = summary["model"]
    if model is None:
        err_console.print(f"no model: COLMAP registered no {min_model_size} images together (see {out / 'colmap.log'})")
        raise typer.Exit(2)
    console.print(f"{model['registered_images']} of {model['images']} images registered, {model['points3D']} points, "
                  f"reprojection error {model['mean_reprojection_error_px']:.2f} px, track length "
                  f"{model['mean_track_length']:.1f} -> {out / 'sparse' / '0'} ({summary['seconds_total']:.0f} s)")
