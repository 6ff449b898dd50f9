"""`samcli prepare ...`: build training and evaluation data."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import console, err_console, progress_bar, user_errors

app = typer.Typer(help="Prepare datasets: homography pairs, MegaDepth indices, synthetic scenes.", no_args_is_help=True)


@app.command("homography")
@user_errors
def homography(
    images: List[Path] = typer.Option(..., "--images", help="Folder of photos (repeatable)."),
    out: Path = typer.Option(..., "--out", help="Output h5 (train split)."),
    num_pairs: int = typer.Option(1000, "--num-pairs", min=1, help="Pairs in total (train + val)."),
    num_keypoints: int = typer.Option(512, "--num-keypoints", min=1),
    features: str = typer.Option("rootsift", "--features", help="rootsift | sift | superpoint"),
    seed: int = typer.Option(0, "--seed"),
    workers: int = typer.Option(1, "--workers", min=1),
    val_fraction: float = typer.Option(0.0, "--val-fraction", min=0.0, max=0.9, help="Photos held out, split by source image."),
    val_out: Optional[Path] = typer.Option(None, "--val-out", help="Val h5 (default: OUT with _val suffix)."),
    only_val: bool = typer.Option(False, "--only-val", help="Write only the val file: pairs from the held-out photos."),
    split_seed: int = typer.Option(0, "--split-seed", help="Seed of the train/val photo split (keep it fixed)."),
    preset: str = typer.Option("train", "--preset", help="Sampler defaults: moderate | train | hard."),
    difficulty: Optional[float] = typer.Option(None, "--difficulty", help="Perspective strength in [0, 1]."),
    max_angle: Optional[float] = typer.Option(None, "--max-angle", help="Rotation bound in degrees."),
    scale_min: Optional[float] = typer.Option(None, "--scale-min"),
    scale_max: Optional[float] = typer.Option(None, "--scale-max"),
    translation: Optional[float] = typer.Option(None, "--translation"),
    photometric: Optional[float] = typer.Option(None, "--photometric", help="Photometric change strength in [0, 1]."),
    min_texture: int = typer.Option(100, "--min-texture", help="Skip photos with fewer SIFT keypoints at 640 px."),
    store_images: bool = typer.Option(False, "--store-images", help="Also store both grayscale views."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    overwrite: bool = typer.Option(False, "--overwrite"),
):
    """Synthesise homography pairs (paper section 4.2) with features and ground truth, into h5."""
    from dataclasses import replace

    from sam.data.homography import PRESETS
    from sam.data.prepare import prepare_homography

    if preset not in PRESETS:
        raise ValueError(f"unknown preset '{preset}': choose one of {', '.join(PRESETS)}")
    cfg = PRESETS[preset]
    overrides = {"difficulty": difficulty, "max_angle": max_angle, "translation": translation, "photometric": photometric}
    cfg = replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    if scale_min is not None or scale_max is not None:
        cfg = replace(cfg, scale=(scale_min or cfg.scale[0], scale_max or cfg.scale[1]))
    with progress_bar() as bar:
        task = bar.add_task("pairs", total=num_pairs, info="")
        report = prepare_homography(images, out, num_pairs, num_keypoints, features, seed, workers, val_fraction,
                                    val_out, cfg, store_images, overwrite, str(superpoint_weights) if superpoint_weights else None,
                                    min_texture, split_seed, only_val, progress=lambda: bar.advance(task))
    if report["unreadable"]:
        err_console.print(f"[yellow]warning:[/] skipped {len(report['unreadable'])} unreadable images")
    if report["textureless"]:
        err_console.print(f"[yellow]notice:[/] skipped {report['textureless']} photos with too little texture")
    parts = [f"{k}: {v['pairs']} pairs" for k, v in report.items() if isinstance(v, dict)]
    console.print(f"{report['train_images']} train / {report['val_images']} val photos; " + ", ".join(parts))
