"""`samcli match IMG0 IMG1`: match one pair, draw it, print a summary."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from sam.defaults import DEFAULT_MAX_KEYPOINTS, DRAWN_MATCHES

from .common import DETECTION_THRESHOLD_HELP, RESIZE_HELP, console, labelled, user_errors

RUNTIME_HELP = ("SAM's runtime: torch (default) | onnx (the exported graph on onnxruntime, fp32; exported once into "
                "~/.cache/sam/onnx; needs pip install 'sam-matcher\\[onnx]').")


def prepare_runtime(runtime: str, weights) -> None:
    """--runtime onnx: refuse bad values / missing ONNX packages in one line, and export the weights into the cache
    (minutes, once) with a line saying so, before the matcher is built."""
    from sam.onnx.runtime import cached_model, cached_path, check_runtime

    if runtime != "onnx":
        check_runtime(runtime)
        return
    from sam.io.weights import weights_path

    from .export import require_onnx_or_exit

    require_onnx_or_exit("onnxruntime")
    path = weights_path(weights)
    if not cached_path(path).is_file():
        require_onnx_or_exit("onnx", "onnxscript")
        labelled("onnx", f"exporting {path.name} to {cached_path(path)} (once)", "dim", highlight=False)
        cached_model(path)


@user_errors
def match(
    image0: Path = typer.Argument(..., help="First image."),
    image1: Path = typer.Argument(..., help="Second image."),
    out: Optional[Path] = typer.Option(None, "--out", help="Picture of the matches (PNG/JPG)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights: a .safetensors file or a shipped model's name, sam_aliked (the default) or sam_sift."),
    max_keypoints: int = typer.Option(DEFAULT_MAX_KEYPOINTS, "--max-keypoints", min=1),
    threshold: Optional[float] = typer.Option(None, "--threshold", min=0.0, max=1.0, help="Match threshold θ."),
    resize: Optional[int] = typer.Option(None, "--resize", min=0, help=RESIZE_HELP),
    ransac: str = typer.Option("homography", "--ransac", help="homography | fundamental | none"),
    ransac_threshold: Optional[float] = typer.Option(None, "--ransac-threshold", min=0.0),
    save: Optional[Path] = typer.Option(None, "--save", help="Write matches to .npz, .json or .h5."),
    groups: bool = typer.Option(True, "--groups/--no-groups", help="Add the group view below the matches."),
    draw_all: bool = typer.Option(False, "--draw-all", help=f"Draw every match, not only the {DRAWN_MATCHES} most confident (statistics and --save keep all)."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    matcher_name: str = typer.Option("sam", "--matcher", help="sam | lightglue | lightglue-full | xfeat-lighterglue | nn | nn-mutual | nn-ratio"),
    features: Optional[str] = typer.Option(None, "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint (default: what the matcher was trained on)."),
    detection_threshold: Optional[float] = typer.Option(None, "--detection-threshold", min=0.0, help=DETECTION_THRESHOLD_HELP),
    dtype: Optional[str] = typer.Option(None, "--dtype", help="SAM's network dtype: auto (default) | float32 (the reference) | bfloat16."),
    runtime: str = typer.Option("torch", "--runtime", help=RUNTIME_HELP),
):
    """Match two images (SAM by default, or a pretrained peer); keypoints and matches in original-image pixels."""
    from rich.table import Table

    from sam.io.images import decode_image
    from sam.matching import Matcher
    from sam.viz import can_write_picture, draw_result, save_image

    if ransac not in ("homography", "fundamental", "none"):
        raise ValueError(f"--ransac must be homography, fundamental or none, not '{ransac}'")
    if save is not None and save.suffix.lower() not in (".npz", ".json", ".h5"):
        raise ValueError(f"--save must end in .npz, .json or .h5, not '{save.suffix}'")
    if out is not None and not can_write_picture(out):  # before matching, not after
        raise ValueError(f"--out must be a picture (.png, .jpg), not '{out.suffix}'")
    # decoded as `match-pairs` and Matcher.match(path) decode them (a colour decode's gray differs by a level in
    # places, which moves keypoints): the same image gives the same matches everywhere; colour only for the picture
    (img0, size0), (img1, size1) = decode_image(image0), decode_image(image1)
    if matcher_name == "sam":
        prepare_runtime(runtime, weights)
    matcher = Matcher(weights, max_keypoints, threshold, features, superpoint_weights=str(superpoint_weights) if superpoint_weights else None,
                      matcher=matcher_name, detection_threshold=detection_threshold, dtype=dtype, runtime=runtime)
    result = matcher.match(img0, img1, resize, ransac, ransac_threshold, original_sizes=(size0, size1))
    for notice in result.notices:
        labelled("notice", notice)
    s = result.summary()
    table = Table(title=f"{image0.name} ↔ {image1.name} · {matcher_name} on {matcher.features}", show_header=False)
    table.add_row("keypoints", f"{s['keypoints0']} / {s['keypoints1']}")
    table.add_row("matches", str(s["matches"]))
    if s["inliers"] is not None:
        table.add_row(f"{ransac} inliers", f"{s['inliers']} ({100 * s['inliers'] / max(1, s['matches']):.0f}%)")
    for stage, ms in s["timings_ms"].items():
        table.add_row(f"time {stage}", f"{ms:.0f} ms")
    console.print(table)
    if out:
        colour0, colour1 = decode_image(image0, grayscale=False)[0], decode_image(image1, grayscale=False)[0]
        save_image(out, draw_result(colour0, colour1, result, groups=groups and matcher.model is not None,
                                    max_lines=None if draw_all else DRAWN_MATCHES))
        console.print(f"picture -> {out}")
    if save:
        result.save(save)
        console.print(f"matches -> {save}")
