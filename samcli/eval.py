"""`samcli eval homography | depth-pairs | hpatches | efficiency`: thin commands over sam.eval (pose lives elsewhere)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import console, labelled, progress_bar, user_errors

MATCHER_HELP = "sam | sam-nogroup | nn | nn-mutual | nn-ratio | lightglue | lightglue-full | xfeat-lighterglue"


def _fmt(v, digits=2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def compact_table(title: str, names, n_text: int, text_width=(16, 6)):
    """A compact table (fits 80 columns): the first `n_text` columns are text that may wrap (at most
    `text_width[i]` wide), the rest right-aligned numbers that never do."""
    from rich import box
    from rich.table import Table

    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False, collapse_padding=True)
    for i, col in enumerate(names):
        if i < n_text:
            table.add_column(col, justify="left", overflow="fold", max_width=text_width[min(i, len(text_width) - 1)])
        else:
            table.add_column(col, justify="right", no_wrap=True, min_width=len(col))
    return table


def _notices(report: dict):
    for n in report.get("notices", []):
        labelled("notice", n)


def homography_table(title: str, reports: list):
    """One row per report of homography kind (eval homography, eval image-pairs): corner-error AUC@1/3/5/10 px,
    precision, recall, F1, matches per pair."""
    table = compact_table(title, ("Matcher", "AUC@1", "AUC@3", "AUC@5", "AUC@10", "Prec.", "Recall", "F1", "m/pair"), 1)
    for r in reports:
        s = r["summary"]
        table.add_row(_label(r), *[_fmt(s.get(f"auc@{t}px")) for t in (1, 3, 5, 10)],
                      _fmt(s["precision"]), _fmt(s["recall"]), _fmt(s["f1"]), _fmt(s["matches_per_pair"], 1))
    return table


def _label(report: dict) -> str:
    w = (report.get("matcher_info") or {}).get("weights")
    return report["matcher"] + (f" ({Path(w).stem})" if w else "")


def _load_compare(paths, kind: str) -> list[dict]:
    from sam.eval.report import load_report

    out = []
    for p in paths:
        r = load_report(p)
        if r.get("kind") != kind:
            raise ValueError(f"{p} is not a {kind} report (kind: {r.get('kind')})")
        out.append(r)
    return out


@user_errors
def homography(
    data: Path = typer.Option(..., "--data", help="h5 pair file (samcli prepare homography), e.g. val.h5."),
    matcher: str = typer.Option("sam", "--matcher", help=MATCHER_HELP),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM safetensors (sam: default shipped weights; sam-nogroup: required)."),
    out: Path = typer.Option(..., "--out", help="JSON report (summary and per-pair rows)."),
    predictions: Optional[Path] = typer.Option(None, "--predictions", help="hloc matches.h5 of the matcher's "
                                               "predictions, written or reused (default: OUT with .matches.h5): re-scoring never reruns the matcher."),
    batch_size: int = typer.Option(8, "--batch-size", min=1),
    max_pairs: Optional[int] = typer.Option(None, "--max-pairs", min=1, help="Evaluate only the first N pairs."),
    threshold: float = typer.Option(3.0, "--threshold", min=0.0, help="Correct-match threshold (px)."),
    ransac_threshold: float = typer.Option(3.0, "--ransac-threshold", min=0.0, help="RANSAC inlier threshold (px)."),
    match_threshold: Optional[float] = typer.Option(None, "--match-threshold", min=0.0, max=1.0, help="SAM's θ (default: from the weights)."),
    compare: List[Path] = typer.Option([], "--compare", help="Earlier homography reports to show in the same table (repeatable)."),
    mask_padding: bool = typer.Option(True, "--mask-padding/--no-mask-padding",
                                      help="Hide the random keypoints that fill images up to K (score 0) from every matcher and the metrics."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda"),
):
    """Table 1: precision / recall / F1 at 3 px and AUC of the RANSAC homography's corner error (1/3/5/10 px)."""

    from sam.data.pairs import PairDataset
    from sam.eval.baselines import build_matcher
    from sam.eval.homography import evaluate_homography
    from sam.eval.report import save_report

    others = _load_compare(compare, "homography")
    dataset = PairDataset(data, max_pairs)
    m = build_matcher(matcher, weights, device, match_threshold)
    with progress_bar() as bar:
        task = bar.add_task(f"homography · {matcher}", total=len(dataset), info="")
        report = evaluate_homography(dataset, m, batch_size, max_pairs, threshold, "ransac", ransac_threshold,
                                     mask_padding=mask_padding, progress=lambda n: bar.advance(task, n),
                                     predictions=predictions or out.with_suffix(".matches.h5"))
    _notices(report)
    save_report(report, out)
    console.print(homography_table(f"Homography estimation · {data.name} · {report['summary']['pairs']} pairs · "
                                   f"corner-error AUC at t px, P / R / F1 at {threshold:g} px (%)", others + [report]))
    console.print(f"report -> {out}")


@user_errors
def depth_pairs(
    data: Path = typer.Option(..., "--data", help="Depth pair file (samcli prepare depth-pairs), e.g. held-out rendered scenes."),
    matcher: str = typer.Option("sam", "--matcher", help=MATCHER_HELP),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM safetensors (sam: default shipped weights)."),
    out: Path = typer.Option(..., "--out", help="JSON report (summary and per-pair rows)."),
    predictions: Optional[Path] = typer.Option(None, "--predictions", help="hloc matches.h5, written or reused "
                                               "(default: OUT with .matches.h5): re-scoring never reruns the matcher."),
    batch_size: int = typer.Option(8, "--batch-size", min=1),
    ransac_threshold: float = typer.Option(1.0, "--ransac-threshold", min=0.0, help="Pixels (divided by the mean focal)."),
    match_threshold: Optional[float] = typer.Option(None, "--match-threshold", min=0.0, max=1.0, help="SAM's θ (default: from the weights)."),
    compare: List[Path] = typer.Option([], "--compare", help="Earlier depth-pairs reports to show in the same table (repeatable)."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda"),
):
    """Relative pose (AUC at 5/10/20 deg) and P / R / F1 of the depth GT matches on a depth pair file's features."""
    from sam.data.pairs import PairDataset
    from sam.eval.baselines import build_matcher
    from sam.eval.depth_pairs import evaluate_depth_pairs
    from sam.eval.report import save_report

    others = _load_compare(compare, "depth-pairs")
    dataset = PairDataset(data)
    m = build_matcher(matcher, weights, device, match_threshold)
    with progress_bar() as bar:
        task = bar.add_task(f"depth pairs · {matcher}", total=len(dataset), info="")
        report = evaluate_depth_pairs(dataset, m, batch_size, ransac_threshold, progress=lambda n: bar.advance(task, n),
                                      predictions=predictions or out.with_suffix(".matches.h5"))
    _notices(report)
    save_report(report, out)
    table = compact_table(f"Depth pairs · {data.name} · {report['summary']['pairs']} pairs · pose AUC (deg), "
                          "P / R / F1 of the GT matches (%)",
                          ("Matcher", "AUC@5", "AUC@10", "AUC@20", "Prec.", "Recall", "F1", "m/pair"), 1)
    for r in others + [report]:
        s = r["summary"]
        table.add_row(_label(r), *[_fmt(s["auc"][t]) for t in ("5", "10", "20")], _fmt(s["gt_precision"]),
                      _fmt(s["gt_recall"]), _fmt(s["gt_f1"]), _fmt(s["matches_per_pair"], 1))
    console.print(table)
    console.print(f"report -> {out}")


@user_errors
def hpatches(
    root: Path = typer.Option(..., "--root", help="HPatches sequences folder (i_*/ and v_*/ with 1..6.ppm, H_1_2..H_1_6)."),
    matcher: str = typer.Option("sam", "--matcher", help=MATCHER_HELP),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM safetensors (sam: default shipped weights; sam-nogroup: required)."),
    features: Optional[str] = typer.Option(None, "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint (default: the matcher's features, else rootsift)."),
    max_keypoints: int = typer.Option(1024, "--max-keypoints", min=1),
    resize: Optional[int] = typer.Option(None, "--resize", min=16, help="Extract at this long side (keypoints mapped back)."),
    out: Path = typer.Option(..., "--out", help="JSON report."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="MMA curves (Figure 5 style), PNG."),
    compare: List[Path] = typer.Option([], "--compare", help="Earlier hpatches reports to add to the table and plot (repeatable)."),
    all_sequences: bool = typer.Option(False, "--all-sequences", help="Keep the 8 sequences D2-Net leaves out."),
    ransac_threshold: float = typer.Option(3.0, "--ransac-threshold", min=0.0),
    match_threshold: Optional[float] = typer.Option(None, "--match-threshold", min=0.0, max=1.0),
    superpoint_weights: Optional[Path] = typer.Option(None, "--superpoint-weights"),
    device: str = typer.Option("cpu", "--device"),
    predictions: Optional[Path] = typer.Option(None, "--predictions", help="h5 of the features and matches, written, "
                                               "or scored again without running the matcher when it holds this run's (default: OUT with .matches.h5)."),
):
    """HPatches (D2-Net protocol): MMA at 1..10 px for illumination / viewpoint / overall, corner-error AUC@1/3/5 px."""

    from sam.eval.baselines import build_matcher
    from sam.eval.hpatches import D2NET_EXCLUDED, evaluate_hpatches, list_sequences, plot_mma
    from sam.eval.report import save_report
    from sam.features import build_extractor

    if plot is not None and plot.suffix.lower() != ".png":
        raise ValueError(f"--plot must end in .png, not '{plot.suffix}'")
    others = _load_compare(compare, "hpatches")
    exclude = () if all_sequences else D2NET_EXCLUDED
    seqs = list_sequences(root, exclude)
    m = build_matcher(matcher, weights, device, match_threshold)
    extractor = build_extractor(features or m.features or "rootsift", max_keypoints,
                                str(superpoint_weights) if superpoint_weights else None)
    with progress_bar() as bar:
        task = bar.add_task(f"hpatches · {matcher}", total=len(seqs), info="")
        report = evaluate_hpatches(root, m, extractor, resize, exclude, ransac_threshold=ransac_threshold,
                                   progress=lambda name: bar.update(task, advance=1, info=name),
                                   predictions=predictions or out.with_suffix(".matches.h5"))
    _notices(report)
    save_report(report, out)
    reports = others + [report]
    n_i = report["summary"]["illumination"]["sequences"]
    table = compact_table(f"HPatches · {n_i} illumination + {len(seqs) - n_i} viewpoint sequences · {report['features']} "
                   f"≤{max_keypoints} keypoints · MMA at t px and corner-error AUC (%)",
                   ("Matcher", "split", "MMA@1", "MMA@3", "MMA@5", "MMA@10", "AUC@1", "AUC@3", "AUC@5", "m/pair"), 2)
    for r in reports:
        for split, short in (("overall", "all"), ("illumination", "illum"), ("viewpoint", "view")):
            s = r["summary"][split]
            table.add_row(_label(r) if split == "overall" else "", short,
                          *[_fmt(s["mma"].get(str(t)), 1) for t in (1, 3, 5, 10)],
                          *[_fmt(s.get(f"auc@{t}px"), 1) for t in (1, 3, 5)], _fmt(s["matches_per_pair"], 1))
    console.print(table)
    console.print(f"report -> {out}")
    if plot is not None:
        labels = {}
        for r in reports:
            label = _label(r)
            while label in labels:
                label += "'"
            labels[label] = r
        plot_mma(labels, plot, title=f"HPatches MMA ({report['features']})")
        console.print(f"plot -> {plot}")


@user_errors
def efficiency(
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM safetensors (default: the shipped weights if present, "
                                           "else the paper-size model with random weights)."),
    keypoints: List[int] = typer.Option([512, 1024, 2048], "--keypoints", help="Keypoint counts, e.g. --keypoints 512 1024 2048."),
    more_keypoints: List[int] = typer.Argument(None, hidden=True),
    repeats: int = typer.Option(10, "--repeats", min=1, help="Timed forward passes per count (median reported)."),
    warmup: int = typer.Option(2, "--warmup", min=0),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch intra-op threads."),
    device: str = typer.Option("cpu", "--device"),
    out: Optional[Path] = typer.Option(None, "--out", help="JSON report."),
):
    """Table 6: parameter count and median matcher runtime on random inputs (one pair, torch.inference_mode)."""
    import torch

    from sam.eval.efficiency import measure_efficiency
    from sam.eval.report import save_report
    from sam.io.weights import DEFAULT_WEIGHTS
    from sam.model import SAM, load_sam

    counts = list(keypoints) + list(more_keypoints or [])
    if any(n < 1 for n in counts):
        raise ValueError("keypoint counts must be positive")
    if threads:
        torch.set_num_threads(threads)
    if weights is not None or DEFAULT_WEIGHTS.is_file():
        model, label = load_sam(weights or DEFAULT_WEIGHTS, device)[0], str(weights or DEFAULT_WEIGHTS)
    else:
        model, label = SAM(), "paper-size SAM (default config, random weights)"
        labelled("notice", "no weights given and none shipped: timing the paper-size model with random weights")
    with progress_bar() as bar:
        task = bar.add_task("efficiency", total=len(counts), info="")
        report = measure_efficiency(model, counts, repeats, warmup, device, progress=lambda n: bar.advance(task))
    report["model"] = label
    table = compact_table(f"Efficiency · {label} · {report['device']}, {report['threads']} threads",
                   ("Method", "#Params (M)", "Runtime (ms, median)", "min", "max"), 1, (22,))
    for r in report["rows"]:
        table.add_row(f"SAM @{r['keypoints']} keypoints", f"{report['params_m']:.2f}", f"{r['median_ms']:.1f}",
                      f"{r['min_ms']:.1f}", f"{r['max_ms']:.1f}")
    console.print(table)
    if out is not None:
        save_report(report, out)
        console.print(f"report -> {out}")


@user_errors
def pair(
    image0: Path = typer.Argument(..., help="First image."),
    image1: Path = typer.Argument(..., help="Second image."),
    homography: Path = typer.Option(..., "--homography", help="Ground-truth H_0to1: text 3x3 or OpenCV .xml/.yml."),
    matcher: List[str] = typer.Option(["sam", "nn-mutual", "nn-ratio"], "--matcher", help=MATCHER_HELP + " (repeatable)"),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM safetensors (default: the shipped weights)."),
    max_keypoints: int = typer.Option(1024, "--max-keypoints", min=1),
    features: str = typer.Option("rootsift", "--features", help="rootsift | sift | aliked | aliked-n16rot | xfeat | superpoint (the same keypoints for every matcher)."),
    resize: Optional[int] = typer.Option(None, "--resize", min=16),
    threshold: float = typer.Option(3.0, "--threshold", min=0.0, help="Correct-match threshold (px)."),
    out: Optional[Path] = typer.Option(None, "--out", help="JSON report."),
):
    """One real pair with a GT homography: correct matches, precision at 3 px, corner error, per matcher."""
    from rich.table import Table

    from sam.eval.baselines import build_matcher
    from sam.eval.pair import evaluate_image_pair
    from sam.eval.report import save_report
    from sam.features import build_extractor

    extractor = build_extractor(features, max_keypoints)
    rows = []
    for name in matcher:
        m = build_matcher(name, weights if name.startswith("sam") else None)
        rows.append(evaluate_image_pair(image0, image1, homography, m, extractor, resize, threshold))
    table = Table(title=f"{image0.name} -> {image1.name} · {features} {max_keypoints} keypoints · correct = error < {threshold:g} px")
    for col in ("matcher", "matches", "correct", "precision %", "corner err px"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r["matcher"], str(r["matches"]), str(r["correct"]), f"{r['precision']:.1f}", f"{r['corner_error']:.2f}")
    console.print(table)
    if out is not None:
        save_report({"image0": str(image0), "image1": str(image1), "homography": str(homography), "rows": rows}, out)
        console.print(f"report -> {out}")


def register(eval_app: typer.Typer) -> None:
    eval_app.command("pair")(pair)
    eval_app.command("homography")(homography)
    eval_app.command("depth-pairs")(depth_pairs)
    eval_app.command("hpatches")(hpatches)
    eval_app.command("efficiency")(efficiency)
