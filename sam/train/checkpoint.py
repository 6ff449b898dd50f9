"""Training checkpoints: written atomically (a crash mid-write keeps the last good one), loaded with
`weights_only=True` (no code runs from a checkpoint)."""
from __future__ import annotations

from pathlib import Path

import torch

from ..io.atomic import atomic_output


def save_checkpoint(path, model, optimizer, scheduler, step: int, best_f1: float, config: dict) -> None:
    state = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "step": step,
        "best_f1": best_f1,
        "rng_torch": torch.get_rng_state(),
        "config": config,
    }
    if torch.cuda.is_available():
        state["rng_cuda"] = torch.cuda.get_rng_state_all()
    with atomic_output(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"unreadable checkpoint {path}: {str(e).splitlines()[0]}") from e
