"""Configs: YAML files merged over defaults, with `key.sub=value` overrides (YAML-parsed). Unknown keys
are an error, so a typo never silently trains the wrong model."""
from __future__ import annotations

import copy
import re
from pathlib import Path

import yaml

from .data.augment import default_conf as augment_default_conf
from .data.views import default_conf as recombine_default_conf
from .model.matcher import default_conf as model_default_conf

DEFAULT_CONFIG = {
    "model": dict(model_default_conf),
    "data": {
        "train": None,           # a pair file or a list of them (set by --data, repeatable / --val)
        "val": None,
        "max_train_pairs": None,
        "val_pairs": 200,        # pairs used for the periodic validation
        "ground_truth_px": None,  # [positive, negative]: training homography pairs relabelled at these radii
                                  # (stored: 3, 5 px; between them a keypoint is ignored by the loss)
        "ground_truth_ties": "index",  # keypoints at one position (SIFT's orientation twins) in the training
                                       # homography pairs' labels: "index" (the first one, as stored) or
                                       # "descriptor" (relabelled: paired by descriptor similarity)
        "mask_padding": False,   # hide the random padding keypoints (score 0) from the model and the loss
        "batch_by_part": False,  # with several training files, every batch from one file: no padding of
                                 # 512-keypoint pairs to another file's 1024 (sam.train.loop.BatchOrder)
        "recombine": dict(recombine_default_conf),  # train on every two views of a photo (sam.data.views)
        "augment": dict(augment_default_conf),  # swap / keypoint subsets / flip of training pairs (sam.data.augment)
        "format": "pairs",       # pairs (h5 of `prepare homography`) | megadepth (index of `prepare megadepth`)
        "megadepth": {           # options of data.format megadepth (sam.data.build_dataset)
            "root": None,        # dataset root (default: the one stored in the index)
            "long_side": 960,    # images resized to this long side (paper: 960x720)
            "num_keypoints": 1024,
            "features": "rootsift",
            "cache": None,       # features.h5 of `prepare megadepth --features-cache` (else extracted on the fly)
            "superpoint_weights": None,
        },
    },
    "train": {
        "seed": 0,
        "init_weights": None,    # start from these weights (SAM safetensors or a run's checkpoint_*.safetensors): fine-tuning
        "freeze": [],            # parameter-name prefixes kept fixed (e.g. [layers., input_proj]): trains the rest only
        "epochs": 10,
        "max_steps": None,       # stop early (the schedule still spans `epochs`, unless schedule_steps)
        "schedule_steps": None,  # length of the lr schedule in steps (default: epochs * steps per epoch)
        "batch_size": 8,
        "optimizer": "adamw",    # adamw | adam (sam.train.loop.OPTIMIZERS); weight decay on matrices only
        "lr": 1.0e-4,
        "lr_scaling": [],        # [[factor, [name parts]], ...]: parameters named so train at factor x lr (glue-factory's)
        "weight_decay": 0.01,
        "warmup_epochs": 1.0,
        "warmup_steps": None,    # overrides warmup_epochs
        "schedule": "cosine",    # cosine | constant
        "min_lr_ratio": 0.0,
        "grad_clip": 1.0,
        "teacher_weight": 0.0,   # lambda_t of the distillation term (data from `samcli prepare teacher`); 0: off
        "log_every": 10,
        "val_every": 500,
        "checkpoint_every": 100,
        "keep_every": None,      # also keep checkpoint_step<N>.safetensors every N steps (for weight averaging)
        "num_threads": None,     # torch intra-op threads (None: torch's default)
        "bf16": "auto",          # autocast of the network: auto (bf16 on AMX/AVX512-BF16 CPUs and CUDA) | true | false
        "compile": False,        # torch.compile (CUDA)
        "device": "auto",
        "log_samples": False,    # each rank writes the sample indices it trained on (DDP checks)
    },
}


class _Loader(yaml.SafeLoader):
    """YAML that also reads 1e-4 as a float (YAML 1.1's resolver wants a dot: 1.0e-4)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
               |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
               |\.[0-9_]+(?:[eE][-+][0-9]+)?
               |[-+]?\.(?:inf|Inf|INF)
               |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def read_yaml(text: str):
    return yaml.load(text, Loader=_Loader)


def merge(base: dict, update: dict, path: str = "") -> dict:
    """Recursive merge; keys absent from `base` are an error (except under free-form dicts), and so is text
    where the default is a number."""
    out = copy.deepcopy(base)
    for k, v in (update or {}).items():
        where = f"{path}{k}"
        if k not in out:
            raise KeyError(f"unknown config key '{where}'")
        if isinstance(out[k], dict) and isinstance(v, dict):
            out[k] = merge(out[k], v, where + ".")
        else:
            number = (int, float)
            if isinstance(out[k], number) and not isinstance(out[k], bool) and isinstance(v, str):
                raise ValueError(f"config key '{where}' takes a number, not '{v}'")
            out[k] = v
    return out


def parse_override(item: str) -> dict:
    """'a.b=value' -> {'a': {'b': yaml(value)}}"""
    if "=" not in item:
        raise ValueError(f"override '{item}' must look like key.sub=value")
    key, value = item.split("=", 1)
    nested = read_yaml(value) if value != "" else None
    for part in reversed(key.strip().split(".")):
        nested = {part: nested}
    return nested


def load_config(path=None, overrides=(), base: dict | None = None) -> dict:
    cfg = copy.deepcopy(base or DEFAULT_CONFIG)
    if path:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config not found: {path}")
        cfg = merge(cfg, read_yaml(path.read_text()) or {})
    for item in overrides:
        cfg = merge(cfg, parse_override(item))
    return cfg


def dump_config(cfg: dict) -> str:
    return yaml.safe_dump(cfg, sort_keys=False)
