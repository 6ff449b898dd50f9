"""`samcli eval pose`: relative pose AUC on SuperGlue pairs files (YFCC, ScanNet) or a MegaDepth index."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import DETECTION_THRESHOLD_HELP, console, labelled, parse_thetas, progress_bar, sweep_report_path, user_errors


@user_errors
def pose(
    pairs: Optional[Path] = typer.Option(None, "--pairs", help="SuperGlue pairs file with GT: name0 name1 rot0 rot1 K0 K1 T_0to1."),
    image_dir: Optional[Path] = typer.Option(None, "--image-dir", help="Folder the names of --pairs are relative to."),
    megadepth_index: Optional[Path] = typer.Option(None, "--megadepth-index", help="Index of `samcli prepare megadepth`."),
    root: Optional[Path] = typer.Option(None, "--root", help="MegaDepth root (default: the one stored in the index)."),
    out: Path = typer.Option(..., "--out", help="Report (.json)."),
    matcher: str = typer.Option("sam", "--matcher", help="sam | nn | nn-mutual | nn-ratio | lightglue | lightglue-full | xfeat-lighterglue (| sam-nogroup)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights (default: the shipped ones)."),
    features: Optional[str] = typer.Option(None, "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint (default: the matcher's own, else rootsift)."),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    detection_threshold: Optional[float] = typer.Option(None, "--detection-threshold", min=0.0, help=DETECTION_THRESHOLD_HELP),
    max_keypoints: Optional[int] = typer.Option(None, "--max-keypoints", min=1, help="Keypoints per image (default: 1024; "
                                                "with --as-matched, match-pairs' default)."),
    resize: Optional[int] = typer.Option(None, "--resize", min=0, help="Long side of the images in pixels (0: original "
                                         "size; default: 960)."),
    as_matched: bool = typer.Option(False, "--as-matched", help="Extract as `samcli match-pairs` does: each image at its own "
                                    "size, resized by the extractor as the matcher is used (ALIKED: long side 1024), not --resize."),
    reversed_order: bool = typer.Option(False, "--reversed", help="Match each pair with its images exchanged (the pose "
                                        "inverted): the other image order."),
    ransac: str = typer.Option("ransac", "--ransac", help="ransac | magsac | lmeds (cv2.findEssentialMat)."),
    ransac_threshold: float = typer.Option(1.0, "--ransac-threshold", min=0.0, help="Pixels (divided by the mean focal)."),
    confidence: float = typer.Option(0.99999, "--confidence", min=0.0, max=1.0),
    ransac_seeds: int = typer.Option(1, "--ransac-seeds", min=1, help="Estimate each pair once per RANSAC seed (0, 1, ...) and "
                                     "report the mean AUC over seeds: differences between matchers without the luck of one sample draw."),
    ratio: float = typer.Option(0.8, "--ratio", help="Lowe ratio of nn-ratio."),
    match_threshold: Optional[float] = typer.Option(None, "--match-threshold", help="SAM's threshold on the assignment "
                                                    "(LightGlue's filter threshold; default: the weights' own)."),
    thetas: Optional[str] = typer.Option(None, "--thetas", help="Also score the stored matches at these higher match "
                                         "thresholds, comma-separated (SAM, LightGlue; each ≥ the run's): what a run at "
                                         "each would give, for choosing θ on validation pairs."),
    sweep_reports: bool = typer.Option(False, "--sweep-reports", help="With --thetas, also write each θ's whole report "
                                       "(per-pair records) as OUT-STEM.thetaθ.json, for `samcli eval compare`."),
    max_pairs: Optional[int] = typer.Option(None, "--max-pairs", min=1),
    device: str = typer.Option("cpu", "--device"),
    overwrite: bool = typer.Option(False, "--overwrite"),
    predictions: Optional[Path] = typer.Option(None, "--predictions", help="h5 of the features and matches, written, "
                                               "or scored again without running the matcher when it holds this run's (default: a temporary file)."),
):
    """Relative pose: essential matrix from the matches, exact and approximate AUC at 5/10/20 deg, precision, matching score."""
    from sam.eval.baselines import build_matcher
    import json

    from sam.eval.pose import (RANSAC_METHODS, evaluate_pose, megadepth_samples, pairs_file_samples, pose_report,
                               read_pose_pairs, reverse_samples)
    from sam.eval.pose import sweep_reports as pose_sweep_reports
    from sam.eval.report import save_report
    from sam.defaults import DEFAULT_MAX_KEYPOINTS
    from sam.features import build_extractor, detection_threshold_attr
    from sam.features.base import require_descriptor_dim

    if (pairs is None) == (megadepth_index is None):
        raise ValueError("pass either --pairs (with --image-dir) or --megadepth-index")
    if pairs is not None and image_dir is None:
        raise ValueError("--pairs needs --image-dir")
    if image_dir is not None and not image_dir.is_dir():
        raise FileNotFoundError(f"image folder not found: {image_dir}")
    if ransac not in RANSAC_METHODS:
        raise ValueError(f"unknown --ransac '{ransac}': choose one of {', '.join(RANSAC_METHODS)}")
    if out.suffix.lower() != ".json":
        raise ValueError(f"the report is JSON: --out must end in .json, not '{out.suffix}'")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    if as_matched and resize is not None:
        raise ValueError("--as-matched reads every image at its own size and resizes it as the matcher is used: drop --resize")
    sweep = parse_thetas(thetas) if thetas else ()
    if sweep_reports and not sweep:
        raise ValueError("--sweep-reports writes the reports of --thetas: give --thetas too")
    for t in sweep if sweep_reports else ():
        if sweep_report_path(out, t).exists() and not overwrite:
            raise FileExistsError(f"{sweep_report_path(out, t)} exists (use --overwrite to replace it)")
    if max_keypoints is None:
        max_keypoints = DEFAULT_MAX_KEYPOINTS if as_matched else 1024
    m = build_matcher(matcher, weights, device, match_threshold=match_threshold, ratio=ratio)
    feats = features or m.features or "rootsift"
    # as matched, keypoints come back in the pixels of the image as read, so K needs no scaling
    extractor = build_extractor(feats, max_keypoints, str(superpoint_weights) if superpoint_weights else None,
                                detection_threshold, as_matched=as_matched)
    require_descriptor_dim(extractor.descriptor_dim, m.input_dim, feats, f"matcher '{m.name}'")
    detection = detection_threshold_attr(extractor)
    extraction = "as-matched" if as_matched else "long-side"
    skipped: list = []
    long_side = None if as_matched else (960 if resize is None else resize or None)
    if pairs is not None:
        pose_pairs = read_pose_pairs(pairs)[:max_pairs] if max_pairs else read_pose_pairs(pairs)
        total, samples, source = len(pose_pairs), pairs_file_samples(pose_pairs, image_dir, long_side, skipped), {
            "pairs": str(pairs), "image_dir": str(image_dir)}
    else:
        from sam.data.megadepth import read_index

        n = len(read_index(megadepth_index)["pairs"])
        total = min(n, max_pairs) if max_pairs else n
        samples = megadepth_samples(megadepth_index, root, long_side, max_pairs, skipped)
        source = {"megadepth_index": str(megadepth_index), "root": str(root) if root else None}
    pair_order = "reversed" if reversed_order else "forward"
    if reversed_order:
        samples = reverse_samples(samples)
    attrs = {"sam_predictions": "sam-pose-predictions", "sam_matcher": matcher, "sam_pair_order": pair_order,
             "sam_matcher_info": json.dumps(m.info, sort_keys=True, default=str), "sam_features": feats,
             "sam_max_keypoints": max_keypoints, "sam_detection_threshold": detection,
             "sam_long_side": long_side or 0, "sam_extraction": extraction, "sam_max_pairs": max_pairs or 0,
             "sam_source": json.dumps(source, sort_keys=True)}
    reuse = predictions is not None and predictions.exists()  # scored again: no image is read, no matcher runs
    with progress_bar() as bar:
        task = bar.add_task("pose", total=total, info="")
        per_pair, timings, sweep_rows = evaluate_pose(samples, m, extractor, ransac_threshold, confidence, ransac,
                                                      progress=lambda n0, n1: bar.update(task, advance=1, info=n1),
                                                      predictions=predictions, attrs=attrs, seeds=ransac_seeds,
                                                      thetas=sweep)
        if reuse:
            bar.update(task, completed=total)
        if not per_pair:  # inside the bar, so that it disappears and the error is the only line
            raise ValueError(f"no pair could be evaluated ({len(skipped)} skipped: {skipped[0][2] if skipped else 'none'})")
    settings = {"matcher": matcher, "matcher_info": m.info, "features": feats, "max_keypoints": max_keypoints,
                "detection_threshold": detection,
                "image_long_side": long_side, "extraction": extraction, "pair_order": pair_order, "ransac": {"method": ransac, "threshold_px": ransac_threshold,
                                                         "confidence": confidence, "normalised_by": "mean focal",
                                                         "seeds": ransac_seeds},
                "epipolar_threshold": 5e-4, "predictions": str(predictions) if predictions else None,
                "predictions_reused": reuse, **source}
    report = pose_report(per_pair, skipped, timings, settings, sweep_rows)
    save_report(report, out)
    if sweep_reports:
        for row, swept in zip(sweep_rows, pose_sweep_reports(settings, skipped, sweep_rows)):
            save_report(swept, sweep_report_path(out, row["theta"]))
    if skipped:
        labelled("warning", f"skipped {len(skipped)} pairs with unreadable images (listed in the report)")
    s = report["summary"]
    auc = " / ".join(f"{v:.1f}" for v in s["auc"].values())
    approx = " / ".join(f"{v:.1f}" for v in s["approx_auc"].values())
    seeds = f" (mean of {ransac_seeds} RANSAC seeds)" if ransac_seeds > 1 else ""
    console.print(f"{matcher}: {s['pairs']} pairs · AUC@5/10/20 {auc}{seeds} · approx. {approx} · precision {s['precision']:.1f} "
                  f"· matching score {s['matching_score']:.1f} -> {out}")
    for row in report.get("theta_sweep", []):
        where = f" -> {sweep_report_path(out, row['theta'])}" if sweep_reports else ""
        console.print(f"θ {row['theta']:g}: AUC@5/10/20 {' / '.join(f'{v:.1f}' for v in row['auc'].values())} · precision "
                      f"{row['precision']:.1f} · {row['matches_per_pair']:.1f} matches per pair{where}")
