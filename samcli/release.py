"""`samcli release` and `samcli lightglue-start`: the weights files of a release, thin commands over sam.release."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import console, user_errors


@user_errors
def release(
    weights: List[Path] = typer.Argument(..., metavar="CHECKPOINT_OR_WEIGHTS", show_default=False,
                                         help="A run's model.safetensors, released weights or a training checkpoint "
                                         "(checkpoint_*.safetensors); several of one architecture are averaged uniformly "
                                         "(the first one's config and metadata are kept)."),
    out: Path = typer.Option(..., "--out", help="The released weights (.safetensors)."),
    theta: Optional[float] = typer.Option(None, "--theta", min=0.0, max=1.0,
                                          help="Match threshold θ, chosen on validation pairs, never on test pairs "
                                          "(default: the first weights' own)."),
    recipe: Optional[str] = typer.Option(None, "--recipe", help="How the weights were trained (config, start, steps), for the metadata."),
    data: Optional[str] = typer.Option(None, "--data", help="What they were trained on, for the metadata."),
    threshold_from: Optional[str] = typer.Option(None, "--threshold-from", help="How θ was chosen, for the metadata."),
    width_confidence: Optional[float] = typer.Option(None, "--width-confidence", help="A LightGlue start only: add "
                                                     "LightGlue-ALIKED's confidence and matchability heads and prune "
                                                     "points at inference with this confidence (LightGlue: 0.99)."),
    depth_confidence: float = typer.Option(-1.0, "--depth-confidence", help="With --width-confidence: early stopping "
                                           "at this confidence (-1: off; SAM's head is trained on the last layer's "
                                           "tokens only)."),
    bidirectional: bool = typer.Option(False, "--bidirectional", help="Score both image orders at inference "
                                       "(model.bidirectional)."),
    features: Optional[str] = typer.Option(None, "--features", help="The features a checkpoint was trained on "
                                           "(default: read from its training data, config data.train)."),
    storage: str = typer.Option("float32", "--storage", help="float32 | float16 (half the file, as the shipped "
                                "weights; loaded as float32)."),
):
    """Write released weights: θ and a description of how they were made in the metadata, optionally the uniform
    average of several weights and LightGlue's adaptive heads."""
    from sam.release import release_weights

    meta = release_weights(weights, out, theta, recipe=recipe, data=data, threshold_from=threshold_from,
                           width_confidence=width_confidence, depth_confidence=depth_confidence,
                           bidirectional=bidirectional, features=features, storage=storage)
    parts = [f"{meta['features']} features"] + ([f"step {meta['step']}"] if "step" in meta else [])
    parts += [f"the average of {len(weights)} weights"] if len(weights) > 1 else []
    parts += ["LightGlue's adaptive heads"] if width_confidence is not None else []
    console.print(f"{out}: {', '.join(parts)}, θ = {meta['match_threshold']:g}", highlight=False, markup=False,
                  soft_wrap=True)


@user_errors
def lightglue_start(
    dustbin: float = typer.Option(..., "--dustbin", help="The dustbin score (LightGlue's similarities: ~0-40)."),
    out: Path = typer.Option(..., "--out", help="The weights (.safetensors)."),
    theta: float = typer.Option(0.2, "--theta", min=0.0, max=1.0, help="Match threshold θ."),
    features: str = typer.Option("aliked", "--features", help="The 128-d features the weights are for: aliked (the "
                                 "peer's own), rootsift or sift (start from the peer's input projection; need fine-tuning)."),
    adaptive_heads: bool = typer.Option(False, "--adaptive-heads", help="Copy the peer's confidence and matchability "
                                        "heads too (sam.model.adaptive; depth / width confidence stay -1, off)."),
    seed: int = typer.Option(0, "--seed", help="Draw of SAM's own parts (group tokens, grouping)."),
):
    """Write a SAM whose transformer is pretrained LightGlue-ALIKED's, to fine-tune from (train.init_weights) or to
    score as it is."""
    from sam.release import lightglue_start as write_start

    meta = write_start(out, dustbin, features=features, match_threshold=theta, adaptive_heads=adaptive_heads, seed=seed)
    console.print(f"{out}: LightGlue-ALIKED's transformer for {meta['features']} features, dustbin {dustbin:g}, "
                  f"θ = {meta['match_threshold']:g}", highlight=False, markup=False, soft_wrap=True)
