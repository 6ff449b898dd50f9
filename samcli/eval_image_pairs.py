"""`samcli eval image-pairs --data SET --out R.json`: the match-pairs pipeline on image pairs with known homographies
(sam.eval.image_pairs), scored as `eval homography` scores pair files."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from sam.defaults import DEFAULT_MAX_KEYPOINTS

from .common import DETECTION_THRESHOLD_HELP, RESIZE_HELP, console, parse_thetas, progress_bar, sweep_report_path, user_errors

MATCHER_HELP = "sam | lightglue | lightglue-full | nn | nn-mutual | nn-ratio | xfeat-lighterglue"


@user_errors
def image_pairs(
    data: Path = typer.Option(..., "--data", help="Image-pair set (samcli prepare capture-pairs): images/, pairs.txt, homographies.h5."),
    out: Path = typer.Option(..., "--out", help="JSON report (summary and per-pair rows)."),
    matcher: str = typer.Option("sam", "--matcher", help=MATCHER_HELP),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights: a .safetensors file or a shipped name (sam_aliked, the default; sam_sift)."),
    features: Optional[str] = typer.Option(None, "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint (default: what the weights or the peer were trained on, else rootsift)."),
    max_keypoints: int = typer.Option(DEFAULT_MAX_KEYPOINTS, "--max-keypoints", min=1, help="Keypoints per image (default: match-pairs' default)."),
    resize: Optional[int] = typer.Option(None, "--resize", min=0, help=RESIZE_HELP),
    threshold: Optional[float] = typer.Option(None, "--threshold", min=0.0, max=1.0, help="Match threshold θ (SAM) or filter threshold (LightGlue)."),
    detection_threshold: Optional[float] = typer.Option(None, "--detection-threshold", min=0.0, help=DETECTION_THRESHOLD_HELP),
    features_h5: Optional[Path] = typer.Option(None, "--features-h5", help="hloc features.h5, written or reused (default: OUT with .features.h5; "
                                               "matchers of the same features, keypoints and resize may share one)."),
    predictions: Optional[Path] = typer.Option(None, "--predictions", help="hloc matches.h5, written or reused (default: OUT with .matches.h5): "
                                               "a complete file of the same settings is scored again without matching."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", min=1, help="Pairs per model call (default: match-pairs', 1 on CPU)."),
    match_px: float = typer.Option(3.0, "--match-px", min=0.0, help="Correct-match threshold (px)."),
    ransac_threshold: float = typer.Option(3.0, "--ransac-threshold", min=0.0, help="MAGSAC++ inlier threshold (px)."),
    thetas: Optional[str] = typer.Option(None, "--thetas", help="Also score the stored matches at these higher match "
                                         "thresholds, comma-separated (SAM, LightGlue; each ≥ the run's): what a run at "
                                         "each would give, for choosing θ on validation pairs."),
    sweep_reports: bool = typer.Option(False, "--sweep-reports", help="With --thetas, also write each θ's whole report "
                                       "(per-pair rows) as OUT-STEM.thetaθ.json, for `samcli eval compare`."),
    reversed_order: bool = typer.Option(False, "--reversed", help="Match each pair with its images exchanged (the "
                                        "homography inverted): the other image order. Pass the forward run's "
                                        "--features-h5 to reuse its features; the matches get their own file."),
    compare: List[Path] = typer.Option([], "--compare", help="Earlier image-pairs reports to show in the same table (repeatable)."),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
    dtype: Optional[str] = typer.Option(None, "--dtype", help="SAM's network dtype: auto | float32."),
):
    """Match an image-pair set as `samcli match-pairs` does (its resize and keypoint defaults), then score the hloc
    files: P / R / F1 of the matches at 3 px, AUC of the MAGSAC++ homography's corner error (1/3/5/10 px)."""
    import torch

    from sam.eval.image_pairs import evaluate_image_pairs, read_image_pair_set
    from sam.eval.image_pairs import sweep_reports as image_pairs_sweep_reports
    from sam.eval.report import load_report, save_report
    from sam.matching import Matcher

    from .eval import _notices, homography_table

    others = []
    for p in compare:
        r = load_report(p)
        if r.get("evaluation") != "image-pairs":
            raise ValueError(f"{p} is not an eval image-pairs report")
        others.append(r)
    if out.suffix.lower() != ".json":
        raise ValueError(f"--out must be a .json report, not '{out.name}'")
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    sweep = parse_thetas(thetas) if thetas else ()
    if sweep_reports and not sweep:
        raise ValueError("--sweep-reports writes the reports of --thetas: give --thetas too")
    pair_set = read_image_pair_set(data)  # bad input is refused before a model is loaded
    m = Matcher(weights, max_keypoints, threshold, features, device, matcher=matcher, dtype=dtype,
                detection_threshold=detection_threshold)
    features_h5 = features_h5 or out.with_suffix(".features.h5")
    predictions = predictions or out.with_suffix(".matches.h5")
    with progress_bar() as bar:
        tasks = {}

        def progress(stage: str, done: int, total: int):
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total, info="")
            bar.update(tasks[stage], completed=done)

        report, sweep_rows = evaluate_image_pairs(pair_set.root, m, features_h5, predictions, resize, batch_size, match_px,
                                      ransac_threshold, progress=progress, thetas=sweep,
                                      reversed_order=reversed_order)
    _notices(report)
    save_report(report, out)
    if sweep_reports:  # written as --out is
        for row, swept in zip(sweep_rows, image_pairs_sweep_reports(report, sweep_rows)):
            save_report(swept, sweep_report_path(out, row["theta"]))
    info = report["matcher_info"]
    order = " (images exchanged)" if reversed_order else ""
    console.print(homography_table(f"Image pairs · {data.name}{order} · {report['summary']['pairs']} pairs · {info['extractor']} "
                                   f"≤{info['max_keypoints']} at {info['resize']} px · MAGSAC++ corner-error AUC, "
                                   f"P / R / F1 at {match_px:g} px (%)", others + [report]))
    for row in report.get("theta_sweep", []):
        where = f" -> {sweep_report_path(out, row['theta'])}" if sweep_reports else ""
        console.print(f"θ {row['theta']:g}: P {row['precision']:.1f} · R {row['recall']:.1f} · F1 {row['f1']:.1f} · "
                      f"AUC@10 {row['auc@10px']:.1f} · {row['matches_per_pair']:.1f} matches per pair{where}")
    console.print(f"report -> {out} ({report['time_s']:.0f} s)")
