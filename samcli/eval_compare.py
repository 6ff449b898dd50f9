"""`samcli eval compare`: paired bootstrap of F1 differences between homography reports (sam.eval.bootstrap)."""
from __future__ import annotations

from typing import List

import typer

from .common import console, user_errors


@user_errors
def compare(
    base: str = typer.Argument(..., metavar="BASE.json", help="The reference: an `eval homography` report, or reports "
                               "joined by commas (their pairs pooled)."),
    others: List[str] = typer.Argument(..., metavar="OTHER.json", show_default=False,
                                       help="Reports of other matchers on the same pairs (joined by commas as BASE)."),
    draws: int = typer.Option(4000, "--draws", min=1, help="Bootstrap resamplings of the pairs."),
    seed: int = typer.Option(0, "--seed", help="Seed of the resampling."),
):
    """F1 of BASE with its bootstrap standard deviation, then each OTHER's F1 difference to BASE with its 95 % interval:
    the pairs resampled with replacement, one draw for every report, F1 as `eval homography` computes it."""
    from sam.eval.bootstrap import paired_bootstrap

    r = paired_bootstrap(base, list(others), draws, seed)
    b = r["base"]
    console.print(f"{b['name']}: F1 {b['f1']:.1f}, bootstrap sd {b['sd']:.2f} ({b['pairs']} pairs, {b['draws']} draws)",
                  highlight=False, markup=False, soft_wrap=True)
    for o in r["others"]:
        console.print(f"{o['name']}: {o['diff']:+.1f} F1, 95 % interval [{o['low']:+.1f}, {o['high']:+.1f}]",
                      highlight=False, markup=False, soft_wrap=True)
