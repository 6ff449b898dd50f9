"""Ablation study (paper Tables 3-5): train every variant with the same budget, seed and data, evaluate
each on the validation pairs with the homography evaluation, and lay the results out as the paper's tables.

Run layout: OUT/<variant>/ is a `sam.train.loop.Trainer` run directory plus `ablation_spec.json` (the
resolved settings), `eval_homography.json` (the full evaluation) and `result.json` (written last: its
presence marks the variant finished). OUT/ablation.json gathers every variant and the tables.
Re-running skips finished variants and resumes unfinished ones from their `checkpoint_last.safetensors`.
"""
from __future__ import annotations

import copy
import hashlib
import json
import time
from pathlib import Path

from ..config import DEFAULT_CONFIG, merge, parse_override, read_yaml
from .report import load_report, save_report

# name: (config overrides, description). "full" is the paper's model: it is the last row of every table.
VARIANTS = {
    "full": ({}, "the full model: group token selection, full token grouping, hard assignment, group-level score"),
    "random_tokens": ({"model.group_token": "random"}, "random image tokens as group tokens"),
    "learnable_tokens": ({"model.group_token": "learnable"}, "learnable parameters as group tokens"),
    "no_pre_attention": ({"model.pre_attention": False}, "token grouping without pre-attention"),
    "no_spatial_mlp": ({"model.spatial_mlp": False}, "token grouping without the spatial MLP"),
    "soft_assignment": ({"model.hard_assignment": False}, "soft instead of hard assign-attention"),
    "no_channel_mlp": ({"model.channel_mlp": False}, "token grouping without the channel MLP"),
    "no_group_score": ({"model.group_score": False}, "point-level score only (SuperGlue-like)"),
}

TABLES = [
    {"name": "table3", "title": "Table 3: group token",
     "rows": [("random_tokens", "(i) random"), ("learnable_tokens", "(ii) learnable parameters"), ("full", "(iii) selection")]},
    {"name": "table4", "title": "Table 4: token grouping module",
     "rows": [("no_pre_attention", "(i) w/o pre-attention"), ("no_spatial_mlp", "(ii) w/o spatial MLP"),
              ("soft_assignment", "(iii) w soft attention"), ("no_channel_mlp", "(iv) w/o channel MLP"), ("full", "(v) full")]},
    {"name": "table5", "title": "Table 5: multi-level score",
     "rows": [("no_group_score", "(i) w/o group-level score"), ("full", "(ii) w group-level score")]},
]

DEFAULT_ABLATION = {
    "budget_steps": 2000,   # training steps per variant (the lr schedule spans exactly this budget)
    "variants": "all",      # or a list of names from VARIANTS
    "eval": {"batch_size": 16, "max_pairs": None, "threshold_px": 3.0, "ransac": "ransac", "ransac_threshold_px": 3.0},
    "base": {},             # a training config, merged over sam.config.DEFAULT_CONFIG
}


def variants_help() -> str:
    return "; ".join(f"{name} ({', '.join(f'{k}={v}' for k, v in o.items()) or 'no change'})" for name, (o, _) in VARIANTS.items())


def load_ablation_config(path=None, overrides: dict | None = None) -> dict:
    """The ablation settings: YAML at `path` merged over DEFAULT_ABLATION (unknown keys are an error);
    `base` is resolved to a full training config."""
    cfg = copy.deepcopy(DEFAULT_ABLATION)
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config not found: {path}")
        doc = read_yaml(path.read_text()) or {}
        if not isinstance(doc, dict):
            raise ValueError(f"{path} is not a mapping of ablation settings")
        base = doc.pop("base", {}) or {}
        cfg = merge({k: v for k, v in cfg.items() if k != "base"}, doc)
        cfg["base"] = base
    cfg = merge(cfg, overrides or {}) if overrides else cfg
    cfg["base"] = merge(DEFAULT_CONFIG, cfg["base"] or {})
    names = list(VARIANTS) if cfg["variants"] in ("all", None) else list(cfg["variants"])
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown ablation variant(s) {', '.join(unknown)}: choose from {', '.join(VARIANTS)}")
    cfg["variants"] = names
    if int(cfg["budget_steps"]) < 1:
        raise ValueError("budget_steps must be at least 1")
    return cfg


def variant_config(base: dict, name: str, train_data, budget_steps: int) -> dict:
    """The training config of one variant: base + its overrides, `budget_steps` steps with the lr schedule
    spanning them, no periodic validation (every variant is evaluated once, at the end)."""
    cfg = copy.deepcopy(base)
    for key, value in VARIANTS[name][0].items():
        cfg = merge(cfg, parse_override(f"{key}={json.dumps(value)}"))
    cfg["data"]["train"] = str(Path(train_data).resolve())
    cfg["data"]["val"] = None
    cfg["train"]["max_steps"] = int(budget_steps)
    cfg["train"]["schedule_steps"] = int(budget_steps)
    return cfg


def fingerprint(train_cfg: dict, val_data, eval_cfg: dict) -> str:
    doc = {"train": train_cfg, "val": str(Path(val_data).resolve()), "eval": eval_cfg}
    return hashlib.sha1(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _check_spec(vdir: Path, fp: str, what: str):
    spec = vdir / "ablation_spec.json"
    if spec.is_file() and load_report(spec).get("fingerprint") != fp:
        raise ValueError(f"{vdir} {what} with other settings (budget, config or data): "
                         f"use another --out, or delete {vdir} to redo it")


def run_variant(name: str, acfg: dict, train_data, val_data, out, quiet: bool = True, log=print) -> dict:
    """Train (or resume) and evaluate one variant; returns its result. A finished variant is read back."""
    from ..train.loop import Trainer
    from .baselines import build_matcher
    from .homography import evaluate_homography

    vdir = Path(out) / name
    cfg = variant_config(acfg["base"], name, train_data, acfg["budget_steps"])
    ev = acfg["eval"]
    fp = fingerprint(cfg, val_data, ev)
    result_path = vdir / "result.json"
    if result_path.is_file():
        result = load_report(result_path)
        if result.get("fingerprint") != fp:
            _check_spec(vdir, fp, "was run")
            raise ValueError(f"{vdir} was run with other settings: use another --out, or delete {vdir} to redo it")
        log(f"{name}: finished earlier, skipped")
        return {**result, "status": "skipped"}
    resume = (vdir / "checkpoint_last.safetensors").is_file()
    if resume:
        _check_spec(vdir, fp, "was started")
    save_report({"variant": name, "fingerprint": fp, "overrides": VARIANTS[name][0], "config": cfg,
                 "val": str(Path(val_data).resolve()), "eval": ev}, vdir / "ablation_spec.json")
    log(f"{name}: {'resuming' if resume else 'training'} ({VARIANTS[name][1]}), {acfg['budget_steps']} steps")
    t0 = time.time()
    trained = Trainer(cfg, vdir, resume=resume, quiet=quiet, overwrite=not resume).run()
    train_s = time.time() - t0
    matcher_name = "sam" if cfg["model"]["group_score"] else "sam-nogroup"
    matcher = build_matcher(matcher_name, vdir / "model.safetensors")
    t0 = time.time()
    report = evaluate_homography(val_data, matcher, batch_size=int(ev["batch_size"]), max_pairs=ev["max_pairs"],
                                 threshold=float(ev["threshold_px"]), ransac=ev["ransac"],
                                 ransac_threshold=float(ev["ransac_threshold_px"]))
    report["variant"] = name
    save_report(report, vdir / "eval_homography.json")
    result = {"variant": name, "fingerprint": fp, "overrides": VARIANTS[name][0], "description": VARIANTS[name][1],
              "steps": trained["steps"], "resumed": resume, "train_s_this_session": train_s,
              "eval_s": time.time() - t0, "params": matcher.info["params"], "summary": report["summary"],
              "weights": str(vdir / "model.safetensors")}
    save_report(result, result_path)
    s = report["summary"]
    log(f"{name}: P {s['precision']:.2f} R {s['recall']:.2f} F1 {s['f1']:.2f} AUC@10px {s.get('auc@10px', 0):.2f}")
    return {**result, "status": "resumed" if resume else "trained"}


def ablation_tables(results: dict) -> list[dict]:
    """The paper's tables from {variant: result}; rows of variants not run are left out."""
    out = []
    for t in TABLES:
        rows = [{"variant": v, "label": label, **{k: results[v]["summary"].get(k) for k in ("precision", "recall", "f1", "auc@10px")}}
                for v, label in t["rows"] if v in results]
        if rows:
            out.append({"name": t["name"], "title": t["title"], "rows": rows})
    return out


def run_ablation(config=None, train_data=None, val_data=None, out="runs/ablation", budget_steps: int | None = None,
                 only=None, quiet: bool = True, log=print) -> dict:
    """Every variant (or those in `only`) trained and evaluated; writes OUT/ablation.json and returns it."""
    for label, p in (("training", train_data), ("validation", val_data)):
        if p is None:
            raise ValueError(f"no {label} data: pass --data TRAIN.h5 and --val VAL.h5")
        if not Path(p).is_file():
            raise FileNotFoundError(f"{label} pairs not found: {p}")
    if Path(train_data).resolve() == Path(val_data).resolve():
        raise ValueError("--data and --val are the same file: evaluate on held-out pairs")
    from ..data.pairs import open_pairs

    for p in (train_data, val_data):  # truncated or foreign files fail here, before any variant folder is made
        open_pairs(p).close()
    acfg = config if isinstance(config, dict) else load_ablation_config(config)
    acfg = copy.deepcopy(acfg)
    if budget_steps is not None:
        if budget_steps < 1:
            raise ValueError("--budget-steps must be at least 1")
        acfg["budget_steps"] = int(budget_steps)
    names = list(acfg["variants"])
    if only:
        unknown = [n for n in only if n not in VARIANTS]
        if unknown:
            raise ValueError(f"unknown ablation variant(s) {', '.join(unknown)}: choose from {', '.join(VARIANTS)}")
        names = [n for n in VARIANTS if n in set(only)]
    out = Path(out)
    results, status = {}, {}
    for name in names:
        r = run_variant(name, acfg, train_data, val_data, out, quiet, log)
        status[name] = r.pop("status")
        results[name] = r
    for name in VARIANTS:  # variants finished by an earlier run with the same settings (e.g. another --only)
        path = out / name / "result.json"
        if name not in results and path.is_file():
            cfg = variant_config(acfg["base"], name, train_data, acfg["budget_steps"])
            r = load_report(path)
            if r.get("fingerprint") == fingerprint(cfg, val_data, acfg["eval"]):
                results[name], status[name] = r, "earlier"
    results = {n: results[n] for n in VARIANTS if n in results}
    report = {"kind": "ablation", "budget_steps": acfg["budget_steps"], "seed": acfg["base"]["train"]["seed"],
              "model": acfg["base"]["model"], "train": str(Path(train_data).resolve()), "val": str(Path(val_data).resolve()),
              "status": status, "variants": results, "tables": ablation_tables(results)}
    save_report(report, out / "ablation.json")
    return report
