"""`samcli train`: config-driven training (works under torchrun for DDP)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import console, progress_bar, user_errors


@user_errors
def train(
    config: Path = typer.Option(Path("configs/homography.yaml"), "--config", help="YAML config."),
    data: List[Path] = typer.Option([], "--data", help="Training pair file (repeatable: the files are mixed, e.g. homography + depth pairs)."),
    val: Optional[Path] = typer.Option(None, "--val", help="Validation pairs h5."),
    out: Path = typer.Option(..., "--out", help="Run directory."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", min=1),
    overrides: List[str] = typer.Option([], "--set", help="key.sub=value (YAML value), repeatable."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out exactly."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Start over in an existing run directory."),
    quiet: bool = typer.Option(False, "--quiet", help="Plain log lines instead of a progress bar."),
):
    """Train SAM on h5 pairs; writes config.yaml, metrics.jsonl, checkpoints, model.safetensors, curves.png."""
    from sam.config import load_config
    from sam.train.loop import Trainer

    cfg = load_config(config, overrides)
    if data:
        cfg["data"]["train"] = str(data[0]) if len(data) == 1 else [str(p) for p in data]
    if val:
        cfg["data"]["val"] = str(val)
    if max_steps:
        cfg["train"]["max_steps"] = max_steps
    trainer = Trainer(cfg, out, resume=resume, quiet=quiet, overwrite=overwrite)
    if quiet:
        result = trainer.run()
    else:
        with progress_bar() as bar:
            task = bar.add_task("train", total=trainer.stop_step, completed=trainer.start_step, info="")
            result = trainer.run(lambda done, total, info: bar.update(task, completed=done, info=info))
    console.print(f"done: {result['steps']} steps, best val F1 {result['best_f1']:.2f} -> {out / 'model.safetensors'}")
