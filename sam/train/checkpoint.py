"""Training checkpoints as safetensors: the tensors of the model, the optimizer state and the RNG, plus one JSON
metadata entry (step, best F1, config, optimizer hyper-parameters, scheduler state). Nothing pickled is written
or read, so a checkpoint can never run code. Written atomically: a crash mid-write keeps the last good one.

Tensor names: `model/<name>`, `optimizer/<param index>/<key>` (e.g. exp_avg), `rng/torch`, `rng/cuda/<device>`.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from ..io.atomic import atomic_output
from ..io.weights import read_safetensors

FORMAT = "sam-checkpoint"
SUFFIX = ".safetensors"


def _json_default(value):
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"checkpoint metadata cannot hold {type(value).__name__}")


def checkpoint_tensors(state: dict) -> tuple[dict, dict]:
    """(flat tensors, JSON-able rest) of a checkpoint dict as `load_checkpoint` returns it."""
    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in state["model"].items()}
    scalars = {}
    for index, entries in state["optimizer"]["state"].items():
        for key, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"optimizer/{index}/{key}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(index), {})[key] = value
    tensors["rng/torch"] = state["rng_torch"]
    for i, rng in enumerate(state.get("rng_cuda", [])):
        tensors[f"rng/cuda/{i}"] = rng
    rest = {"step": int(state["step"]), "best_f1": float(state["best_f1"]), "config": state["config"],
            "optimizer_param_groups": state["optimizer"]["param_groups"], "optimizer_scalars": scalars,
            "scheduler": state["scheduler"]}
    return tensors, rest


def save_checkpoint(path, model, optimizer, scheduler, step: int, best_f1: float, config: dict) -> None:
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
             "step": step, "best_f1": best_f1, "rng_torch": torch.get_rng_state(), "config": config}
    if torch.cuda.is_available():
        state["rng_cuda"] = torch.cuda.get_rng_state_all()
    write_checkpoint(path, state)


def write_checkpoint(path, state: dict) -> None:
    from safetensors.torch import save_file

    tensors, rest = checkpoint_tensors(state)
    meta = {"format": FORMAT, "checkpoint": json.dumps(rest, default=_json_default)}
    with atomic_output(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def is_checkpoint(path) -> bool:
    """Whether `path` is a training checkpoint (rather than released weights), by its metadata."""
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            return (f.metadata() or {}).get("format") == FORMAT
    except Exception:
        return False


def load_checkpoint(path) -> dict:
    """{"model", "optimizer", "scheduler", "step", "best_f1", "rng_torch", ["rng_cuda"], "config"}; ValueError in
    one line for anything that is not a SAM checkpoint (a pickled `checkpoint_*.pt` of older versions included:
    nothing pickled is ever loaded)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.suffix == ".pt":
        raise ValueError(f"{path} is a pickled checkpoint of an older version: only safetensors checkpoints are "
                         "read (nothing pickled is loaded); start a new run from its run's model.safetensors "
                         "(train.init_weights) instead")
    try:
        tensors, meta = read_safetensors(path)
        if meta.get("format") != FORMAT:
            raise ValueError("no 'sam-checkpoint' metadata")
        rest = json.loads(meta["checkpoint"])
    except (ValueError, KeyError) as e:
        raise ValueError(f"unreadable checkpoint {path}: {str(e).splitlines()[0]}") from e
    model = {k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")}
    opt_state: dict = {}
    for index, entries in rest["optimizer_scalars"].items():
        opt_state.setdefault(int(index), {}).update(entries)
    for k, v in tensors.items():
        if k.startswith("optimizer/"):
            _, index, key = k.split("/", 2)
            opt_state.setdefault(int(index), {})[key] = v
    out = {"model": model, "optimizer": {"state": opt_state, "param_groups": rest["optimizer_param_groups"]},
           "scheduler": rest["scheduler"], "step": rest["step"], "best_f1": rest["best_f1"],
           "rng_torch": tensors["rng/torch"], "config": rest["config"]}
    cuda = sorted((k for k in tensors if k.startswith("rng/cuda/")), key=lambda k: int(k.rsplit("/", 1)[1]))
    if cuda:
        out["rng_cuda"] = [tensors[k] for k in cuda]
    return out
