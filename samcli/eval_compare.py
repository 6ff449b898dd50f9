"""`samcli eval compare`: paired bootstrap of the F1 differences between homography reports, or of the pose AUC
differences between pose reports (sam.eval.bootstrap)."""
from __future__ import annotations

from typing import List

import typer

from .common import console, user_errors


@user_errors
def compare(
    base: str = typer.Argument(..., metavar="BASE.json", help="The reference: an `eval homography` / `eval image-pairs` "
                               "or an `eval pose` report, or reports joined by commas (their pairs pooled)."),
    others: List[str] = typer.Argument(..., metavar="OTHER.json", show_default=False,
                                       help="Reports of other matchers on the same pairs (joined by commas as BASE)."),
    draws: int = typer.Option(4000, "--draws", min=1, help="Bootstrap resamplings of the pairs."),
    seed: int = typer.Option(0, "--seed", help="Seed of the resampling."),
):
    """F1 of BASE with its bootstrap standard deviation, then each OTHER's F1 difference to BASE with its 95 % interval:
    the pairs resampled with replacement, one draw for every report, F1 as `eval homography` computes it; beside it
    the same of the corner-error AUC@10 px where the reports have one. Pose
    reports: the AUC at 5 / 10 / 20° instead. A pair pooled in both image orders is drawn as one."""
    from sam.eval.bootstrap import paired_bootstrap, paired_pose_bootstrap, report_kind

    def show(text: str):
        console.print(text, highlight=False, markup=False, soft_wrap=True)

    pose = report_kind(base.split(",")[0]) == "pose"
    r = (paired_pose_bootstrap if pose else paired_bootstrap)(base, list(others), draws, seed)
    b = r["base"]
    count = f"{b['pairs']} pairs" + (f" in {b['rows']} rows" if b["rows"] != b["pairs"] else "") + f", {b['draws']} draws"
    if not pose:
        auc = b["auc10"] == b["auc10"]  # NaN: no pair has a corner error
        base_auc = f"; AUC@10 px {b['auc10']:.1f}, sd {b['auc10_sd']:.2f}" if auc else ""
        show(f"{b['name']}: F1 {b['f1']:.1f}, bootstrap sd {b['sd']:.2f}{base_auc} ({count})")
        for o in r["others"]:
            other_auc = (f"; {o['auc10_diff']:+.1f} AUC@10 px [{o['auc10_low']:+.1f}, {o['auc10_high']:+.1f}]"
                         if auc and o["auc10"] == o["auc10"] else "")
            show(f"{o['name']}: {o['diff']:+.1f} F1, 95 % interval [{o['low']:+.1f}, {o['high']:+.1f}]{other_auc}")
        return
    show(f"{b['name']}: pose AUC@5/10/20 {' / '.join(f'{v:.1f}' for v in b['auc'])}, bootstrap sd "
         f"{' / '.join(f'{v:.2f}' for v in b['sd'])} ({count})")
    for o in r["others"]:
        spans = " / ".join(f"[{lo:+.1f}, {hi:+.1f}]" for lo, hi in zip(o["low"], o["high"]))
        show(f"{o['name']}: {' / '.join(f'{d:+.1f}' for d in o['diff'])} AUC@5/10/20, 95 % intervals {spans}")
