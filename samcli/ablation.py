"""`samcli ablation`: train and evaluate the variants of paper Tables 3-5 (sam.eval.ablation)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import console, user_errors

# Kept here as text so that `samcli --help` does not import torch; tests check it against
# sam.eval.ablation.VARIANTS.
VARIANT_NAMES = ("full", "random_tokens", "learnable_tokens", "no_pre_attention", "no_spatial_mlp",
                 "soft_assignment", "no_channel_mlp", "no_group_score")
VARIANTS_HELP = ("full (the paper's model, last row of every table); random_tokens (model.group_token=random); "
                 "learnable_tokens (model.group_token=learnable); no_pre_attention (model.pre_attention=false); "
                 "no_spatial_mlp (model.spatial_mlp=false); soft_assignment (model.hard_assignment=false); "
                 "no_channel_mlp (model.channel_mlp=false); no_group_score (model.group_score=false)")


def print_tables(report: dict) -> None:
    from .eval import compact_table

    for t in report["tables"]:
        table = compact_table(f"{t['title']} · {report['budget_steps']} steps, seed {report['seed']} · "
                              "P / R / F1 at 3 px, corner-error AUC@10px (%)",
                              ("Methods", "variant", "Precision", "Recall", "F1-score", "AUC@10"), 2, (26, 16))
        best = max((r["f1"] for r in t["rows"] if r["f1"] is not None), default=None)
        for r in t["rows"]:
            style = "bold" if r["f1"] is not None and r["f1"] == best else None
            table.add_row(r["label"], r["variant"], *[("–" if r[k] is None else f"{r[k]:.2f}") for k in ("precision", "recall", "f1", "auc@10px")],
                          style=style)
        console.print(table)


@user_errors
def ablation(
    config: Path = typer.Option(Path("configs/ablation.yaml"), "--config", help="Ablation settings (budget, base model, eval)."),
    data: Path = typer.Option(..., "--data", help="Training pairs h5."),
    val: Path = typer.Option(..., "--val", help="Validation pairs h5 (the homography evaluation of every variant)."),
    budget_steps: Optional[int] = typer.Option(None, "--budget-steps", min=1, help="Training steps per variant (default: the config's)."),
    out: Path = typer.Option(Path("runs/ablation"), "--out", help="Output folder: one run folder per variant + ablation.json."),
    only: List[str] = typer.Option([], "--only", help=f"Run only these variants (repeatable): {', '.join(VARIANT_NAMES)}."),
    quiet: bool = typer.Option(False, "--quiet", help="Plain log lines instead of progress bars."),
):
    """Ablation of Tables 3-5: same budget and seed per variant; finished variants are skipped, unfinished ones resumed."""
    from sam.eval.ablation import run_ablation

    report = run_ablation(config, data, val, out, budget_steps, only or None, quiet, log=lambda m: console.print(m, highlight=False))
    print_tables(report)
    console.print(f"report -> {out / 'ablation.json'}")


ablation.__doc__ += "\n\nVariants (Tables 3-5): " + VARIANTS_HELP + "."
