"""Training checkpoints: written atomically (a crash mid-write keeps the last good one), loaded with
`weights_only=True` (no code runs from a checkpoint)."""
from __future__ import annotations

import pickle
from pathlib import Path

import torch

from ..io.atomic import atomic_output
from ..io.weights import torch_load_tensors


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
        return torch_load_tensors(path)
    except Exception as e:
        reason = str(e).splitlines()[0] if str(e).strip() else e.__class__.__name__
        if "weights_only" in str(e) or isinstance(e, pickle.UnpicklingError):  # torch's advice would be to unpickle it
            reason = "it holds Python objects besides tensors, and checkpoints are only loaded with weights_only=True"
        raise ValueError(f"unreadable checkpoint {path}: {reason}") from e
