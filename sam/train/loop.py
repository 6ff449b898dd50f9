"""The training loop: config-driven, exact resume, optional DDP. Used by `samcli train` and ablations.

A run directory holds config.yaml, metrics.jsonl, checkpoint_last.safetensors / checkpoint_best.safetensors (sam.train.checkpoint; checkpoint_step<N> every train.keep_every steps),
model.safetensors (the final weights) and curves.png.
"""
from __future__ import annotations

import bisect
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from ..cancel import check_cancelled
from ..config import dump_config
from ..data import GROUND_TRUTH_TIES, build_dataset
from ..data.augment import augment_pairs, check_conf as check_augment_conf
from ..data.augment import default_conf as augment_default_conf
from ..data.pairs import collate, ignore_padding, to_model_input
from ..eval.metrics import gt_match_counts, pair_match_counts, summarize
from ..features.base import require_descriptor_dim
from ..io.atomic import write_text_atomic
from ..io.weights import read_weights, save_weights, state_mismatch
from ..model import SAM
from ..model.losses import distillation_loss
from ..precision import autocast_dtype
from . import distributed as dist_utils
from .checkpoint import is_checkpoint, load_checkpoint, save_checkpoint


# adamw: decoupled weight decay (the paper's); adam: the same decay added to the gradient (L2)
OPTIMIZERS = {"adamw": torch.optim.AdamW, "adam": torch.optim.Adam}


def lr_factor(step: int, warmup: int, total: int, schedule: str, min_ratio: float) -> float:
    """Linear warm-up then cosine decay (or constant), as a multiple of the base learning rate."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if schedule == "constant" or total <= warmup:
        return 1.0
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


class BatchOrder:
    """Step -> sample indices, a pure function of (seed, step, rank): resuming at step s replays the data
    order exactly, and ranks see disjoint shards of each epoch's permutation.

    With `part_ends` (the cumulative sizes of a sam.data.mix.DatasetMix) every global batch comes from one part,
    in a shuffled order of whole batches: collate then pads a batch to its own file's keypoint count only. A part's
    last incomplete batch is left out of that epoch (another permutation brings those pairs back)."""

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1,
                 part_ends: list[int] | None = None):
        self.n, self.bs, self.seed, self.rank, self.world = n, batch_size, seed, rank, world
        self.part_ends = list(part_ends) if part_ends else None
        if n // world < batch_size:
            raise ValueError(f"{n} training pairs are fewer than one batch of {batch_size} per process")
        if self.part_ends:
            sizes = np.diff([0, *self.part_ends])
            self.steps_per_epoch = int(sum(s // (batch_size * world) for s in sizes))
            if self.steps_per_epoch == 0:
                raise ValueError(f"no training file holds one batch of {batch_size * world} pairs (data.batch_by_part)")
        else:
            self.steps_per_epoch = max(1, (n // world) // batch_size)
        self._cache = (None, None)

    def _epoch_order(self, epoch: int) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        perm = torch.randperm(self.n, generator=g).tolist()
        if not self.part_ends:
            return perm[self.rank::self.world]
        glob = self.bs * self.world
        parts = [[] for _ in self.part_ends]
        for i in perm:
            parts[bisect.bisect_right(self.part_ends, i)].append(i)
        batches = [p[k:k + glob] for p in parts for k in range(0, len(p) - glob + 1, glob)]
        flat = [i for j in torch.randperm(len(batches), generator=g).tolist() for i in batches[j]]
        return flat[self.rank::self.world]  # rank r's step b: the r-th of every `world` items of global batch b

    def __call__(self, step: int) -> list[int]:
        epoch, b = divmod(step, self.steps_per_epoch)
        if self._cache[0] != epoch:
            self._cache = (epoch, self._epoch_order(epoch))
        return self._cache[1][b * self.bs:(b + 1) * self.bs]


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def hide_padding(batch: dict) -> dict:
    """The batch with padding keypoints ignored by the ground truth (the model input masks them)."""
    batch = dict(batch)
    batch["gt_matches0"] = ignore_padding(batch["gt_matches0"], batch["scores0"], batch["scores1"])
    batch["gt_matches1"] = ignore_padding(batch["gt_matches1"], batch["scores1"], batch["scores0"])
    return batch


def validate(model: SAM, dataset, num_pairs: int, batch_size: int, device, mask_padding: bool = False) -> dict:
    """Precision / recall / F1 at 3 px on the first `num_pairs` pairs (eval mode, no Gumbel noise)."""
    was_training = model.training
    model.eval()
    per_pair = []
    n = min(num_pairs, len(dataset))
    for start in range(0, n, batch_size):
        batch = collate([dataset[i] for i in range(start, min(n, start + batch_size))])
        if mask_padding:
            batch = hide_padding(batch)
        pred = model(to_model_input(to_device(batch, device), mask_padding))
        for b in range(len(batch["gt_matches0"])):
            matches0 = pred["matches0"][b].cpu().numpy()
            if "H_0to1" in batch:
                per_pair.append(pair_match_counts(batch["keypoints0"][b].numpy(), batch["keypoints1"][b].numpy(),
                                                  matches0, batch["gt_matches0"][b].numpy(), batch["H_0to1"][b].numpy()))
            else:  # depth + pose ground truth: a match is correct when it is the GT match
                per_pair.append(gt_match_counts(matches0, batch["gt_matches0"][b].numpy()))
    model.train(was_training)
    s = summarize(per_pair)
    return {"precision": s["precision"], "recall": s["recall"], "f1": s["f1"]}


def _read_metrics(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line cut by a crash: drop it and what follows
    return out


def plot_curves(metrics: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.atomic import atomic_output

    train = [m for m in metrics if "loss" in m]
    val = [m for m in metrics if "f1" in m]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    if train:
        steps = np.array([m["step"] for m in train])
        loss = np.array([m["loss"] for m in train])
        ax[0].plot(steps, loss, lw=0.6, alpha=0.5, label="loss")
        if len(loss) > 10:
            k = max(1, len(loss) // 30)
            ax[0].plot(steps[k - 1:], np.convolve(loss, np.ones(k) / k, "valid"), lw=1.5, label="smoothed")
        ax[0].set_xlabel("step"), ax[0].set_ylabel("Loss_m + Loss_g"), ax[0].legend()
    if val:
        for key in ("precision", "recall", "f1"):
            ax[1].plot([m["step"] for m in val], [m[key] for m in val], marker="o", ms=3, label=key)
        ax[1].set_xlabel("step"), ax[1].set_ylabel("% at 3 px (val)"), ax[1].legend()
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# Resuming takes the recipe from the checkpoint and these from the command: they describe the machine it runs on
# (e.g. both cores once a run beside it has finished), not the training.
RESUME_MACHINE_KEYS = ("num_threads", "device")


def initial_weights(path, model) -> dict:
    """The state dict of `train.init_weights` (SAM safetensors or a training checkpoint), checked against
    `model`'s tensor names and shapes so that a mismatch is one clear error, not torch's list."""
    path = Path(path)
    if path.suffix == ".pt" or is_checkpoint(path):
        state = load_checkpoint(path)["model"]
    else:
        state = read_weights(path)[0]
    # weights trained without model.scale_ori: its input weights keep their initial zeros, so the model starts as
    # the one saved (sam.model.encoding)
    own = model.state_dict()
    state = {**state, **{k: own[k] for k in own if k not in state and ".scale_ori." in k}}
    mismatch = state_mismatch(state, model)
    if mismatch:
        raise ValueError(f"train.init_weights {path} does not fit the model (check model.*): {mismatch}")
    return state


def parameter_groups(named: list[tuple[str, torch.nn.Parameter]], lr: float, weight_decay: float,
                     lr_scaling: list) -> list[dict]:
    """Optimizer groups: weight decay on matrices only; `lr_scaling` (train.lr_scaling, glue-factory's) is a list of
    [factor, [name parts]]: a parameter whose name contains one of the parts trains at factor x lr (the first rule
    that names it), e.g. [[30, [scale_ori]]] for new input weights that start at zero beside a trained model. A rule
    that names no parameter is an error (a typo would otherwise change nothing)."""
    rules = []
    for rule in lr_scaling:
        ok = isinstance(rule, (list, tuple)) and len(rule) == 2 and isinstance(rule[0], (int, float)) and rule[0] > 0
        parts = rule[1] if ok else None
        if not ok or not isinstance(parts, (list, tuple)) or not parts or not all(isinstance(p, str) for p in parts):
            raise ValueError(f"train.lr_scaling takes [[factor, [name parts]], ...] with factor > 0, not {lr_scaling}")
        rules.append((float(rule[0]), list(parts)))
    groups: dict = {}
    used = [False] * len(rules)
    for name, p in named:
        factor = 1.0
        for r, (f, parts) in enumerate(rules):
            if any(part in name for part in parts):
                factor, used[r] = f, True
                break
        groups.setdefault((factor, p.ndim >= 2), []).append(p)
    unused = [rules[r][1] for r in range(len(rules)) if not used[r]]
    if unused:
        raise ValueError(f"train.lr_scaling: no trainable parameter's name contains any of {unused[0]}")
    # unscaled matrices, then the other unscaled parameters (the two groups of runs before lr_scaling, so that their
    # checkpoints resume), then the scaled ones; group 0's lr is the one logged
    ordered = sorted(groups.items(), key=lambda kv: (kv[0][0] != 1.0, not kv[0][1]))
    return [{"params": ps, "lr": lr * f, "weight_decay": weight_decay if matrix else 0.0} for (f, matrix), ps in ordered]


def freeze_parameters(model, prefixes: list[str]) -> list[tuple[str, torch.nn.Parameter]]:
    """Switch off gradients of the parameters whose names start with one of `prefixes` (train.freeze) and return the
    others, (name, parameter), for the optimizer. A prefix that names no parameter is an error (a typo would
    otherwise train everything)."""
    names = [n for n, _ in model.named_parameters()]
    unknown = [p for p in prefixes if not any(n.startswith(p) for n in names)]
    if unknown:
        raise ValueError(f"train.freeze: no model parameter starts with {', '.join(map(repr, unknown))}")
    trainable = []
    for n, p in model.named_parameters():
        if any(n.startswith(prefix) for prefix in prefixes):
            p.requires_grad_(False)
        else:
            trainable.append((n, p))
    return trainable


class Trainer:
    def __init__(self, cfg: dict, out_dir, resume: bool = False, quiet: bool = False, overwrite: bool = False):
        self.out = Path(out_dir)
        self.quiet = quiet
        self.rank, self.world = dist_utils.init_distributed()
        last = self.out / "checkpoint_last.safetensors"
        self.start_step, self.best_f1, ckpt = 0, -1.0, None
        if resume:
            if not last.is_file() and last.with_suffix(".pt").is_file():
                load_checkpoint(last.with_suffix(".pt"))  # raises: how to convert an older version's checkpoint
            if not last.is_file():
                raise FileNotFoundError(f"nothing to resume: {last} does not exist")
            ckpt = load_checkpoint(last)
            max_steps = cfg["train"].get("max_steps")
            machine = {k: cfg["train"][k] for k in RESUME_MACHINE_KEYS}
            cfg = ckpt["config"]
            cfg["train"]["max_steps"] = max_steps if max_steps is not None else cfg["train"]["max_steps"]
            cfg["train"].update(machine)
            self.start_step, self.best_f1 = int(ckpt["step"]), float(ckpt["best_f1"])
        elif last.is_file() and not overwrite:
            raise FileExistsError(f"{self.out} already holds a run: pass --resume to continue it or --overwrite")
        self.cfg = cfg
        tc = cfg["train"]
        if not cfg["data"]["train"]:
            raise ValueError("no training data: pass --data PAIRS.h5")
        if tc["num_threads"]:
            torch.set_num_threads(int(tc["num_threads"]))
        dev = tc["device"]
        self.device = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if dev == "auto" else dev)
        torch.manual_seed(tc["seed"] + self.rank)
        gt_px = cfg["data"].get("ground_truth_px")  # runs saved before these existed resume without them
        ties = cfg["data"].get("ground_truth_ties") or "index"
        if ties not in GROUND_TRUTH_TIES:
            raise ValueError(f"data.ground_truth_ties must be one of {', '.join(GROUND_TRUTH_TIES)}, got {ties!r}")
        self.train_set = build_dataset(cfg["data"]["train"], cfg, cfg["data"]["max_train_pairs"],
                                       recombine=cfg["data"]["recombine"]["enabled"],
                                       ground_truth_px=tuple(float(v) for v in gt_px) if gt_px else None,
                                       ties_by_descriptor=ties == "descriptor")
        self.val_set = build_dataset(cfg["data"]["val"], cfg) if cfg["data"]["val"] else None
        # runs saved before data.augment existed resume without it
        self.augment = {**augment_default_conf, **(cfg["data"].get("augment") or {})}
        check_augment_conf(self.augment)
        if tc["teacher_weight"] and "teacher" not in self.train_set.attrs:
            raise ValueError(f"train.teacher_weight needs teacher labels: {cfg['data']['train']} has none "
                             "(add them with samcli prepare teacher)")
        dim = int(self.train_set.attrs.get("descriptor_dim", cfg["model"]["input_dim"]))
        require_descriptor_dim(dim, cfg["model"]["input_dim"], f"the data ({cfg['data']['train']})", "model.input_dim")
        part_ends = getattr(self.train_set, "ends", None) if cfg["data"]["batch_by_part"] else None
        self.order = BatchOrder(len(self.train_set), tc["batch_size"], tc["seed"], self.rank, self.world, part_ends)
        spe = self.order.steps_per_epoch
        self.total_steps = int(tc["schedule_steps"] or tc["epochs"] * spe)
        self.stop_step = min(self.total_steps, int(tc["max_steps"])) if tc["max_steps"] else self.total_steps
        warmup = int(tc["warmup_steps"] if tc["warmup_steps"] is not None else tc["warmup_epochs"] * spe)

        self.model = SAM(cfg["model"]).to(self.device)
        trainable = freeze_parameters(self.model, tc.get("freeze") or [])
        if tc["optimizer"] not in OPTIMIZERS:
            raise ValueError(f"unknown train.optimizer '{tc['optimizer']}': choose one of {', '.join(OPTIMIZERS)}")
        self.optimizer = OPTIMIZERS[tc["optimizer"]](
            parameter_groups(trainable, tc["lr"], tc["weight_decay"], tc.get("lr_scaling") or []), lr=tc["lr"])
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, warmup, self.total_steps, tc["schedule"], tc["min_lr_ratio"]))
        if ckpt is None and tc.get("init_weights"):
            self.model.load_state_dict(initial_weights(tc["init_weights"], self.model))
        if ckpt is not None:
            self.model.load_state_dict(ckpt["model"])
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.scheduler.load_state_dict(ckpt["scheduler"])
            torch.set_rng_state(ckpt["rng_torch"])
            if "rng_cuda" in ckpt and torch.cuda.is_available():
                torch.cuda.set_rng_state_all(ckpt["rng_cuda"])
        self.net = self.model
        if self.world > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True)
        if tc["compile"]:
            self.net = torch.compile(self.net)
        self.metrics_path = self.out / "metrics.jsonl"
        if dist_utils.is_main(self.rank):
            self.out.mkdir(parents=True, exist_ok=True)
            write_text_atomic(self.out / "config.yaml", dump_config(cfg))
            # Steps logged after the checkpoint we resume from are replayed: drop them.
            kept = [m for m in _read_metrics(self.metrics_path) if m.get("step", -1) <= self.start_step] if resume else []
            write_text_atomic(self.metrics_path, "".join(json.dumps(m) + "\n" for m in kept))

    # ------------------------------------------------------------------
    def _log(self, record: dict):
        if dist_utils.is_main(self.rank):
            with open(self.metrics_path, "a") as f:
                f.write(json.dumps(record) + "\n")

    def _checkpoint(self, step: int, best: bool = False):
        if not dist_utils.is_main(self.rank):
            return
        save_checkpoint(self.out / "checkpoint_last.safetensors", self.model, self.optimizer, self.scheduler, step, self.best_f1, self.cfg)
        keep = self.cfg["train"].get("keep_every")
        if keep and step % int(keep) == 0:
            save_checkpoint(self.out / f"checkpoint_step{step:07d}.safetensors", self.model, self.optimizer, self.scheduler,
                            step, self.best_f1, self.cfg)
        if best:
            save_checkpoint(self.out / "checkpoint_best.safetensors", self.model, self.optimizer, self.scheduler, step, self.best_f1, self.cfg)

    def train_step(self, step: int) -> float | None:
        tc = self.cfg["train"]
        indices = self.order(step)
        if tc["log_samples"]:
            self.samples_seen.extend(indices)
        items = [self.train_set[i] for i in indices]
        if self.augment["enabled"]:  # a pure function of (seed, step, rank): resumed runs draw the same
            gen = torch.Generator().manual_seed((int(tc["seed"]) * 1_000_003 + step) * 1024 + self.rank)
            items = augment_pairs(items, self.augment, gen)
        batch = to_device(collate(items), self.device)
        mask_padding = self.cfg["data"].get("mask_padding", False)
        if mask_padding:
            batch = hide_padding(batch)
        dtype = autocast_dtype(tc["bf16"], self.device.type)  # optimal transport and losses stay fp32
        with torch.autocast(self.device.type, dtype=dtype, enabled=dtype != torch.float32):
            pred = self.net(to_model_input(batch, mask_padding))
            losses = self.model.loss(pred, batch)
        loss = losses["total"].mean()
        if tc["teacher_weight"]:
            loss = loss + tc["teacher_weight"] * distillation_loss(pred["log_assignment"], batch).mean()
        self.optimizer.zero_grad(set_to_none=True)
        finite = torch.isfinite(loss).to(torch.float32)
        finite = dist_utils.all_reduce_mean(finite)
        if finite.item() < 1.0:  # every rank skips together, so the weights stay identical
            self.scheduler.step()
            return None
        loss.backward()
        if tc["grad_clip"]:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), tc["grad_clip"])
        self.optimizer.step()
        self.scheduler.step()
        return float(dist_utils.all_reduce_mean(loss.detach()).item())

    def run(self, progress=None) -> dict:
        """Train to the stop step. progress(done, total, info): called after each logged step (main rank)."""
        tc = self.cfg["train"]
        main = dist_utils.is_main(self.rank)
        if not main:
            progress = None
        t_last, n_last, recent = time.time(), 0, []
        self.samples_seen = []
        self.model.train()
        last_val = None
        if self.val_set is not None and self.start_step == 0 and main:
            # Step 0 on the curve: a start that training loses (e.g. nn_init's NN quality) shows as a dip.
            self._log({"step": 0, **validate(self.model, self.val_set, self.cfg["data"]["val_pairs"], tc["batch_size"],
                                             self.device, self.cfg["data"].get("mask_padding", False))})
            t_last = time.time()
        for step in range(self.start_step, self.stop_step):
            check_cancelled()  # between steps: the last checkpoint stays the resume point
            loss = self.train_step(step)
            done = step + 1
            if loss is None:
                self._log({"step": done, "skipped": "non-finite loss"})
            else:
                recent.append(loss)
            n_last += tc["batch_size"] * self.world
            if done % tc["log_every"] == 0 or done == self.stop_step:
                dt = max(time.time() - t_last, 1e-9)
                rec = {"step": done, "loss": float(np.mean(recent)) if recent else float("nan"),
                       "lr": self.optimizer.param_groups[0]["lr"], "pairs_per_s": n_last / dt, "time": time.time()}
                self._log(rec)
                if self.quiet and main:
                    print(f"step {done}/{self.stop_step} loss {rec['loss']:.4f} lr {rec['lr']:.2e} {rec['pairs_per_s']:.1f} pairs/s", flush=True)
                if progress:
                    progress(done, self.stop_step, f"loss {rec['loss']:.3f} · {rec['pairs_per_s']:.1f} pairs/s")
                t_last, n_last, recent = time.time(), 0, []
            is_best = False
            if self.val_set is not None and (done % tc["val_every"] == 0 or done == self.stop_step) and main:
                last_val = validate(self.model, self.val_set, self.cfg["data"]["val_pairs"], tc["batch_size"], self.device,
                                    self.cfg["data"].get("mask_padding", False))
                self._log({"step": done, **last_val})
                if last_val["f1"] > self.best_f1:
                    self.best_f1, is_best = last_val["f1"], True
                plot_curves(_read_metrics(self.metrics_path), self.out / "curves.png")
                t_last, n_last = time.time(), 0  # validation time is not training throughput
                if self.quiet:
                    print(f"val step {done}: P {last_val['precision']:.1f} R {last_val['recall']:.1f} F1 {last_val['f1']:.1f}", flush=True)
            keep = tc.get("keep_every")
            if done % tc["checkpoint_every"] == 0 or done == self.stop_step or is_best or (keep and done % int(keep) == 0):
                self._checkpoint(done, best=is_best)
        if main:
            best = self.out / "checkpoint_best.safetensors"
            features = str(self.train_set.attrs.get("features", "rootsift"))
            save_weights(self.model, self.out / "model.safetensors", {"step": self.stop_step, "features": features})
            if best.is_file():  # the release candidate: the best validation F1
                b = load_checkpoint(best)
                m = SAM(self.cfg["model"])
                m.load_state_dict(b["model"])
                save_weights(m, self.out / "model_best.safetensors", {"step": b["step"], "val_f1": b["best_f1"], "features": features})
            plot_curves(_read_metrics(self.metrics_path), self.out / "curves.png")
        if tc["log_samples"]:
            import hashlib

            # Parameters only: BatchNorm running statistics are per rank (DDP broadcasts rank 0's at each step).
            digest = hashlib.sha256(b"".join(p.detach().cpu().numpy().tobytes() for p in self.model.parameters()))
            write_text_atomic(self.out / f"samples_rank{self.rank}.json",
                              json.dumps({"samples": self.samples_seen, "weights_sha256": digest.hexdigest()}))
        dist_utils.barrier()
        return {"steps": self.stop_step, "best_f1": self.best_f1, "last_val": last_val}
