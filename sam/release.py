"""Weights files for a release (the library behind `samcli release` and `samcli lightglue-start`).

`release_weights`: a trained model (a run's model.safetensors, a released file or a training checkpoint), or the
uniform average of several of one architecture (two stages of one training, the last checkpoints of one run), as a
SAM safetensors file with the match threshold θ chosen on validation pairs and a description of how it was made in
its metadata; optionally with LightGlue-ALIKED's confidence and matchability heads (sam.model.adaptive) for a model
whose transformer is LightGlue's. `lightglue_start`: a SAM whose transformer is pretrained LightGlue-ALIKED's
(sam.model.lightglue_start), to fine-tune from (`train.init_weights`) or to score as it is.

Nothing pickled is read: weights and checkpoints are safetensors only (sam.io.weights, sam.train.checkpoint).
"""
from __future__ import annotations

from pathlib import Path

import torch

from .io.weights import save_weights
from .model import SAM, load_sam
from .train.checkpoint import is_checkpoint, load_checkpoint

# Metadata that describes how one file was made: a release writes its own, never its sources'.
DESCRIPTION_KEYS = ("recipe", "data", "match_threshold_from", "averaged_with")
# Metadata of a source that is no longer true of the file written (its storage: this release sets its own).
DROPPED_KEYS = ("format", "config", "storage")


def checkpoint_features(path, config: dict) -> str:
    """The features a checkpoint was trained on: read from its training pair file (config data.train; a mix
    shares one kind of features, sam.data.mix). FileNotFoundError, in one line, when that file is not here."""
    from .data.pairs import PairDataset

    train = config["data"]["train"]
    first = train[0] if isinstance(train, list) else train
    if not Path(first).is_file():
        raise FileNotFoundError(f"{path} is a training checkpoint whose features are read from its training data, "
                                f"{first}, which is not here: name them (--features)")
    return str(PairDataset(first).attrs.get("features", "rootsift"))


def load_any(path, match_threshold: float | None = None, features: str | None = None) -> tuple[SAM, dict]:
    """(SAM in eval mode, decoded metadata) of released weights (a file or a shipped model's name) or of a
    training checkpoint (checkpoint_*.safetensors: metadata "step" and "features"). `features` names a checkpoint's
    features instead of reading them from its training data."""
    if not is_checkpoint(path):
        model, meta = load_sam(path, match_threshold=match_threshold)
        return model, {**meta, **({"features": features} if features else {})}
    ckpt = load_checkpoint(path)
    conf = {**ckpt["config"]["model"], **({"match_threshold": match_threshold} if match_threshold is not None else {})}
    conf.pop("inference_dtype", None)  # a property of the machine, not of the weights (as load_sam)
    model = SAM(conf).eval()
    model.load_state_dict(ckpt["model"])
    return model, {"step": int(ckpt["step"]), "features": features or checkpoint_features(path, ckpt["config"])}


def average_states(states: list[dict], names: list | None = None) -> dict:
    """The uniform average of state dicts of one architecture. Integer buffers (BatchNorm's num_batches_tracked)
    are the first's; a state without model.scale_ori's tensors counts them as zeros (its input weights at zero are
    the model without it, sam.model.encoding). ValueError, naming the file, for a state of another architecture."""
    names = names or [f"state {i}" for i in range(len(states))]
    first = states[0]
    for name, state in zip(names[1:], states[1:]):
        extra = [k for k in state if k not in first]
        missing = [k for k in first if k not in state and ".scale_ori." not in k]
        reshaped = [k for k in first if k in state and state[k].shape != first[k].shape]
        if extra or missing or reshaped:
            example = (extra or missing or reshaped)[0]
            raise ValueError(f"{name} is not of the architecture of {names[0]}: {len(missing)} tensors missing, "
                             f"{len(extra)} unexpected, {len(reshaped)} of another shape (e.g. '{example}')")
    return {k: sum(s[k] if k in s else torch.zeros_like(v) for s in states) / len(states) if v.is_floating_point() else v
            for k, v in first.items()}


def release_weights(weights: list, out, match_threshold: float | None = None, *, recipe: str | None = None,
                    data: str | None = None, threshold_from: str | None = None, width_confidence: float | None = None,
                    depth_confidence: float = -1.0, bidirectional: bool = False, features: str | None = None,
                    storage: str = "float32") -> dict:
    """Write the release of `weights` (one file, or several of one architecture averaged uniformly) to `out` and
    return its metadata (with "match_threshold"). The first file's config and metadata (step, features, ...) are
    kept; θ is `match_threshold` (None: the first file's); `recipe`, `data`, `threshold_from` are the description
    written (a source's own description is not carried over). `width_confidence` adds LightGlue-ALIKED's adaptive
    heads and prunes points at inference (LightGlue: 0.99), `depth_confidence` turns on early stopping too (-1: off;
    SAM's head is trained on the last layer's tokens only); ValueError for a model whose transformer is not
    LightGlue's. `bidirectional` scores both image orders at inference (model.bidirectional). `storage` float16 halves
    the file, as the shipped weights are stored (sam.io.weights.save_weights)."""
    weights = [str(w) for w in weights]
    if not weights:
        raise ValueError("no weights to release")
    if match_threshold is not None and not 0.0 <= match_threshold <= 1.0:
        raise ValueError(f"θ must be in [0, 1], not {match_threshold}")
    if Path(out).suffix != ".safetensors":
        raise ValueError(f"--out must end in .safetensors, not '{Path(out).name}'")
    if any(Path(out).resolve() == Path(w).resolve() for w in weights if Path(w).is_file()):
        raise ValueError(f"{out} is one of the weights released: write the release to a new file")
    model, meta = load_any(weights[0], match_threshold, features)
    if len(weights) > 1:
        # each file's own features are never read: they share the first's (one architecture, one training data)
        states = [model.state_dict()] + [load_any(w, features=meta["features"])[0].state_dict() for w in weights[1:]]
        model.load_state_dict(average_states(states, weights))
    if bidirectional:
        model.conf["bidirectional"] = True
    if width_confidence is not None:
        from .model.lightglue_start import with_adaptive_heads

        try:
            model = with_adaptive_heads(model, depth_confidence, width_confidence)
        except ValueError as e:
            raise ValueError(f"{weights[0]}: {e}") from None
    extra = {k: v for k, v in meta.items() if k not in DROPPED_KEYS + DESCRIPTION_KEYS}
    described = {"recipe": recipe, "data": data, "match_threshold_from": threshold_from,
                 "averaged_with": weights[1:] or None}
    extra.update({k: v for k, v in described.items() if v is not None})
    if storage != "float32":
        extra["storage"] = storage
    save_weights(model, out, extra, storage)
    return {**extra, "match_threshold": model.conf["match_threshold"]}


def lightglue_start(out, dustbin: float, *, features: str = "aliked", match_threshold: float = 0.2,
                    adaptive_heads: bool = False, seed: int = 0) -> dict:
    """Write a SAM whose transformer is pretrained LightGlue-ALIKED's to `out` and return its metadata. `dustbin`:
    the dustbin score (LightGlue's similarities: ~0-40); `features`: the descriptors the weights are for (another
    128-d descriptor than the peer's own, e.g. RootSIFT, starts from the peer's input projection and needs
    fine-tuning to fit it); `adaptive_heads`: copy the peer's confidence and matchability heads too (depth / width
    confidence stay -1, off); `seed`: the draw of SAM's own parts (group tokens, grouping)."""
    from .features import DESCRIPTOR_DIMS
    from .model.lightglue_start import LIGHTGLUE_ALIKED_CONF, sam_from_lightglue
    from .peers import load_lightglue

    if DESCRIPTOR_DIMS.get(features) != LIGHTGLUE_ALIKED_CONF["input_dim"]:
        fit = ", ".join(k for k, d in DESCRIPTOR_DIMS.items() if d == LIGHTGLUE_ALIKED_CONF["input_dim"])
        raise ValueError(f"features '{features}': a LightGlue start takes {LIGHTGLUE_ALIKED_CONF['input_dim']}-d "
                         f"descriptors ({fit})")
    if not 0.0 <= match_threshold <= 1.0:
        raise ValueError(f"θ must be in [0, 1], not {match_threshold}")
    if Path(out).suffix != ".safetensors":
        raise ValueError(f"--out must end in .safetensors, not '{Path(out).name}'")
    model = sam_from_lightglue(load_lightglue("lightglue", adaptive=False), dustbin, seed,
                               match_threshold=match_threshold, adaptive_heads=adaptive_heads)
    extra = {"features": features, "lightglue_start": {"peer": "lightglue", "dustbin": float(dustbin), "seed": seed}}
    save_weights(model, out, extra)
    return {**extra, "match_threshold": model.conf["match_threshold"]}
