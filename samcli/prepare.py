"""`samcli prepare ...`: build training and evaluation data."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple

import typer

from .common import console, labelled, progress_bar, user_errors

app = typer.Typer(help="Prepare datasets: homography pairs, MegaDepth indices, depth pairs, synthetic scenes, teacher labels.", no_args_is_help=True)


@app.command("homography")
@user_errors
def homography(
    images: List[Path] = typer.Option(..., "--images", help="Folder of photos (repeatable)."),
    out: Path = typer.Option(..., "--out", help="Output h5 (train split)."),
    num_pairs: int = typer.Option(1000, "--num-pairs", min=1, help="Pairs in total (train + val)."),
    num_keypoints: int = typer.Option(512, "--num-keypoints", min=1),
    features: str = typer.Option("rootsift", "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint"),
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
    exclude_from: List[Path] = typer.Option([], "--exclude-from", help="Skip the photos (and their variants) of these pair files, e.g. train.h5."),
    store_images: bool = typer.Option(False, "--store-images", help="Also store both grayscale views."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    as_matched: bool = typer.Option(False, "--as-matched", help="Extract features as `samcli match` does (ALIKED: long side 1024, smaller images upsampled), not at the views' own size."),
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
                                    min_texture, split_seed, only_val, exclude_from, progress=lambda: bar.advance(task),
                                    as_matched=as_matched)
    if report["unreadable"]:
        labelled("warning", f"skipped {len(report['unreadable'])} unreadable images")
    if report["textureless"]:
        labelled("notice", f"skipped {report['textureless']} photos with too little texture")
    parts = [f"{k}: {v['pairs']} pairs" for k, v in report.items() if isinstance(v, dict)]
    console.print(f"{report['train_images']} train / {report['val_images']} val photos; " + ", ".join(parts))


@app.command("megadepth")
@user_errors
def megadepth(
    root: Path = typer.Option(..., "--root", help="Dataset root; all paths of the index are relative to it."),
    out: Path = typer.Option(..., "--out", help="Index to write (.npz)."),
    scene_info: Optional[Path] = typer.Option(None, "--scene-info", help="Folder of D2-Net scene_info .npz files (else: COLMAP models below ROOT)."),
    overlap: Tuple[float, float] = typer.Option((0.1, 0.7), "--overlap", help="Pairs with overlap in (LO, HI]."),
    pairs_per_scene: int = typer.Option(200, "--pairs-per-scene", min=1),
    scenes: Optional[List[str]] = typer.Option(None, "--scenes", help="Only these scenes (repeatable, or comma-separated)."),
    scenes_file: Optional[Path] = typer.Option(None, "--scenes-file", help="Only the scenes listed in this file, one per line."),
    bins: int = typer.Option(3, "--bins", min=1, help="Equal-width overlap bins sampled evenly."),
    max_scale_ratio: Optional[float] = typer.Option(None, "--max-scale-ratio", min=1.0, help="Drop pairs whose apparent scale differs more."),
    seed: int = typer.Option(0, "--seed"),
    trust_pickle: bool = typer.Option(False, "--trust-pickle", help="Allow scene_info files that store Python objects (D2-Net's do)."),
    features_cache: Optional[Path] = typer.Option(None, "--features-cache", help="Also extract features of all index images into this h5."),
    features: str = typer.Option("rootsift", "--features", help="Features of --features-cache."),
    num_keypoints: int = typer.Option(1024, "--num-keypoints", min=1, help="Keypoints per image of --features-cache."),
    long_side: int = typer.Option(960, "--long-side", min=0, help="Image long side of --features-cache (0: original)."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    as_matched: bool = typer.Option(False, "--as-matched", help="Extract features as `samcli match` does (ALIKED: long side 1024, smaller images upsampled), not at --long-side itself."),
    overwrite: bool = typer.Option(False, "--overwrite"),
):
    """Index of MegaDepth pairs: scene info (D2-Net .npz or COLMAP sparse model + depth .h5), overlap-binned pairs."""
    from sam.data.megadepth import cache_features, prepare_megadepth

    names = [n.strip() for item in (scenes or []) for n in item.split(",") if n.strip()]
    if scenes_file is not None:
        if not scenes_file.is_file():
            raise FileNotFoundError(f"scenes file not found: {scenes_file}")
        names += [line.split("#", 1)[0].strip() for line in scenes_file.read_text().splitlines()]
        names = [n for n in names if n]
        if not names:
            raise ValueError(f"{scenes_file} lists no scenes")
    if features_cache is not None and features_cache.exists() and not overwrite:
        raise FileExistsError(f"{features_cache} exists (use --overwrite to replace it)")
    with progress_bar() as bar:
        task = bar.add_task("scenes", total=None, info="")
        report = prepare_megadepth(root, out, scene_info, tuple(overlap), pairs_per_scene, names or None, bins, seed,
                                   max_scale_ratio, trust_pickle, overwrite,
                                   on_start=lambda n: bar.update(task, total=n),
                                   progress=lambda name, k: bar.update(task, advance=1, info=f"{name}: {k} pairs"))
    for path, reason in report["skipped"][:5]:
        labelled("skipped", f"{path} ({reason})", highlight=False)
    if len(report["skipped"]) > 5:
        labelled("skipped", f"... {len(report['skipped']) - 5} more images (listed in the index)")
    for name, reason in report["failed_scenes"]:
        labelled("scene skipped", f"{name}: {reason}", highlight=False)
    if report["empty_scenes"]:
        labelled("notice", f"no pair in the overlap range for {len(report['empty_scenes'])} scene(s)")
    console.print(f"{report['scenes']} scenes, {report['images']} images, {report['pairs']} pairs -> {out}")
    if features_cache is not None:
        with progress_bar() as bar:
            task = bar.add_task("features", total=report["images"], info="")
            cache = cache_features(out, features_cache, root, long_side or None, num_keypoints, features,
                                   str(superpoint_weights) if superpoint_weights else None, progress=lambda: bar.advance(task),
                                   as_matched=as_matched)
        console.print(f"features of {cache['images'] - len(cache['failed'])} images -> {features_cache}")


@app.command("depth-pairs")
@user_errors
def depth_pairs(
    index: Path = typer.Option(..., "--index", help="Index of samcli prepare megadepth (MegaDepth or rendered scenes)."),
    out: Path = typer.Option(..., "--out", help="Output pair h5 (depth ground truth, no homography)."),
    features_cache: Optional[Path] = typer.Option(None, "--features-cache", help="features.h5 of prepare megadepth --features-cache."),
    features: str = typer.Option("aliked", "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint"),
    num_keypoints: int = typer.Option(512, "--num-keypoints", min=1),
    long_side: int = typer.Option(640, "--long-side", min=0, help="Images resized to this long side (0: as stored)."),
    root: Optional[Path] = typer.Option(None, "--root", help="Dataset root (default: the index's)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the padding keypoints."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    overwrite: bool = typer.Option(False, "--overwrite"),
):
    """Write the pairs of an index, with features and ground truth from depth, as a pair file: for
    `prepare teacher` and for training beside homography pairs (`train --data H.h5 --data D.h5`)."""
    from sam.data.megadepth import MegaDepthDataset, write_depth_pairs

    dataset = MegaDepthDataset(index, root=root, long_side=long_side or None, num_keypoints=num_keypoints,
                               features=features, cache=features_cache, seed=seed,
                               superpoint_weights=str(superpoint_weights) if superpoint_weights else None)
    with progress_bar() as bar:
        task = bar.add_task("pairs", total=len(dataset), info="")
        report = write_depth_pairs(dataset, out, overwrite, progress=lambda: bar.advance(task))
    for i, reason in report["failed"][:5]:
        labelled("skipped", f"pair {i} ({reason})", highlight=False)
    console.print(f"{report['pairs']} pairs -> {out}")


@app.command("synthetic-scene")
@user_errors
def synthetic_scene(
    out: Path = typer.Option(..., "--out", help="Output folder (MegaDepth layout)."),
    views: int = typer.Option(6, "--views", min=1, help="Cameras: an arc of decreasing overlap, plus one looking away."),
    seed: int = typer.Option(0, "--seed"),
    size: Tuple[int, int] = typer.Option((640, 480), "--size", help="Image width and height."),
    name: str = typer.Option("synthetic", "--name", help="Scene name (folder below OUT)."),
    textures: str = typer.Option("auto", "--textures", help="auto (system wallpapers, else procedural) | procedural | a photo folder."),
    photometric: Optional[str] = typer.Option(None, "--photometric", help="Degrade every view as a camera would "
                                              "(exposure, tone, blur, noise; JPEG): moderate | hard, the capture-pairs presets."),
    layout: str = typer.Option("textured", "--layout", help="textured (photos on every surface) | room (painted walls, "
                               "a low-contrast floor, photos only on the boxes and three posters; the same cameras)."),
    overwrite: bool = typer.Option(False, "--overwrite"),
):
    """Render a small textured scene with exact depth and poses (images, depth .h5, COLMAP model, scene_info, GT pairs)."""
    import numpy as np

    from sam.data.synthetic_scene import make_scene

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file: give a folder")
    with progress_bar() as bar:
        task = bar.add_task("views", total=views, info="")
        report = make_scene(out, views, seed, tuple(size), name, textures, overwrite=overwrite,
                            progress=lambda: bar.advance(task), photometric=photometric, layout=layout)
    ov = np.minimum(report["overlap"], report["overlap"].T)
    off = ov[~np.eye(len(ov), dtype=bool)]
    span = f"overlap {off.min():.2f}..{off.max():.2f}" if len(off) else "one view"
    procedural = sum(t == "procedural" for t in report["textures"])
    console.print(f"{report['views']} views, {report['points3D']} 3D points, {span}, {report['pairs_gt']} GT pairs"
                  f"{f' ({procedural} procedural textures)' if procedural else ''} -> {report['scene_dir']}")


@app.command("teacher")
@user_errors
def teacher(
    data: Path = typer.Option(..., "--data", help="Pair h5 (samcli prepare homography) to label."),
    out: Path = typer.Option(..., "--out", help="Copy of --data with the teacher's labels added."),
    peer: str = typer.Option("lightglue", "--peer", help="lightglue (ALIKED features) | lightglue-disk | xfeat-lighterglue."),
    top_k: int = typer.Option(8, "--top-k", min=1, help="Entries kept per row and column (plus the dustbin)."),
    overwrite: bool = typer.Option(False, "--overwrite"),
):
    """Add a pretrained peer's log-assignment (top-k per row and column + dustbin) for train.teacher_weight."""
    from sam.data.teacher import label_pairs

    with progress_bar() as bar:
        task = bar.add_task("teacher", total=None, info="")
        n = label_pairs(data, out, peer, top_k, overwrite, progress=lambda done, total: bar.update(task, completed=done, total=total))
    console.print(f"{n} pairs labelled by {peer} -> {out}")


@app.command("capture-pairs")
@user_errors
def capture_pairs(
    images: List[Path] = typer.Option(..., "--images", help="Folder of photos (repeatable); never the evaluation images."),
    out: Path = typer.Option(..., "--out", help="Output folder: images/*.jpg, pairs.txt, homographies.h5, capture.json."),
    num_pairs: int = typer.Option(150, "--num-pairs", min=1),
    seed: int = typer.Option(0, "--seed"),
    strength: str = typer.Option("hard", "--strength", help="moderate (roll ±20°, tilt ±15°, zoom 0.7-1.4x) | "
                                 "hard (roll ±45°, tilt ±30°, zoom 0.5-2x); photometry milder for moderate."),
    size: Optional[Tuple[int, int]] = typer.Option(None, "--size", help="Both images' width and height (default: one "
                                                   "of the camera sizes, 1024x768 to 1600x1200, drawn per pair); "
                                                   "e.g. 640 480 for images the matchers upsample."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a set already in OUT (only once the new one is complete)."),
):
    """Image pairs as a camera sees them (turned, tilted, zoomed; exposure, blur, noise, JPEG), with the true
    homographies, for `samcli eval image-pairs`."""
    from sam.data.capture import capture_config, write_capture_set

    cfg = capture_config(strength, **({"sizes": (tuple(size),)} if size else {}))
    with progress_bar() as bar:
        task = bar.add_task(f"capture pairs · {strength}", total=num_pairs, info="")
        report = write_capture_set(images, out, num_pairs, seed, strength, cfg, overwrite, progress=lambda: bar.advance(task))
    if report["unreadable"]:
        labelled("warning", f"skipped {len(report['unreadable'])} unreadable images", highlight=False, soft_wrap=True)
    if report["too_small"] or report["duplicates"]:
        labelled("notice", f"skipped {len(report['too_small'])} images under 640x480 and "
                          f"{len(report['duplicates'])} copies of another (capture.json lists them)", highlight=False, soft_wrap=True)
    console.print(f"{report['pairs']} pairs of {report['photos']} photos -> {out}")


@app.command("capture-training")
@user_errors
def capture_training(
    data: Path = typer.Option(..., "--data", help="Capture set (samcli prepare capture-pairs) of training photos."),
    out: Path = typer.Option(..., "--out", help="Output pair h5, for `samcli prepare teacher` and `samcli train --data`."),
    num_keypoints: int = typer.Option(512, "--num-keypoints", min=1),
    features: str = typer.Option("aliked", "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint"),
    workers: int = typer.Option(1, "--workers", min=1),
    own_size: bool = typer.Option(False, "--own-size", help="Extract at the images' own size instead of as `samcli match` does."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    overwrite: bool = typer.Option(False, "--overwrite"),
):
    """A capture set's pairs as training pairs: features, true homography, ground truth (camera-like changes the
    homography sampler does not draw)."""
    from sam.data.prepare import pair_file_from_capture

    with progress_bar() as bar:
        task = bar.add_task("capture pairs -> pair file", total=None, info="")
        report = pair_file_from_capture(data, out, num_keypoints, features, workers, not own_size,
                                        str(superpoint_weights) if superpoint_weights else None, overwrite,
                                        progress=lambda: bar.advance(task))
    console.print(f"{report['pairs']} pairs -> {out}")
