"""Training: run directory contents, exact resume after kill -9, DDP on gloo, non-finite batches."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import safetensors.torch
import torch
from typer.testing import CliRunner

from sam import SAM
from sam.config import load_config, parse_override
from sam.model import load_sam
from sam.train.checkpoint import load_checkpoint
from samcli.main import app

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"


def _losses(run: Path) -> dict:
    return {m["step"]: m["loss"] for m in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "loss" in m}


def _train_cmd(data, val, out, *extra):
    return [sys.executable, "-m", "samcli.main", "train", "--config", str(TINY), "--data", str(data), "--val", str(val),
            "--out", str(out), "--quiet", "--set", "train.num_threads=1", *extra]


def test_run_directory_contents(tiny_pairs, tmp_path):
    train, val = tiny_pairs
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--val", str(val),
                                 "--out", str(tmp_path / "run"), "--max-steps", "6", "--quiet", "--set", "train.keep_every=3"])
    assert r.exit_code == 0, r.output
    run = tmp_path / "run"
    kept = sorted(p.name for p in run.glob("checkpoint_step*.safetensors"))
    assert kept == ["checkpoint_step0000003.safetensors", "checkpoint_step0000006.safetensors"]
    assert load_checkpoint(run / kept[0])["step"] == 3
    for name in ("config.yaml", "metrics.jsonl", "checkpoint_last.safetensors", "checkpoint_best.safetensors",
                 "model.safetensors", "curves.png"):
        assert (run / name).is_file(), name
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == list(range(1, 7))
    assert all({"loss", "lr"} <= set(r) for r in records if "loss" in r)
    assert any({"precision", "recall", "f1"} <= set(r) for r in records)
    model = load_sam(run / "model.safetensors")[0]
    assert model.conf["descriptor_dim"] == 32 and not model.training
    ckpt = load_checkpoint(run / "checkpoint_last.safetensors")
    assert ckpt["step"] == 6 and ckpt["config"]["train"]["max_steps"] == 6
    # an existing run is not overwritten by accident
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--out", str(run), "--quiet"])
    assert r.exit_code == 1 and "--resume" in r.output


def test_init_weights_starts_from_given_weights(tiny_pairs, tmp_path):
    """train.init_weights loads a safetensors file or a checkpoint; a model that does not fit is one error line."""
    train, val = tiny_pairs
    first = tmp_path / "first"
    base = ["train", "--config", str(TINY), "--data", str(train), "--quiet", "--set", "train.num_threads=1"]
    assert CliRunner().invoke(app, base + ["--out", str(first), "--max-steps", "3"]).exit_code == 0
    start = load_sam(first / "model.safetensors")[0].state_dict()
    fresh = SAM(load_config(TINY)["model"]).state_dict()
    assert any(not torch.equal(start[k], fresh[k]) for k in start)  # trained weights differ from an init
    for i, source in enumerate([first / "model.safetensors", first / "checkpoint_last.safetensors"]):
        run = tmp_path / f"ft{i}"
        # lr 0: AdamW changes nothing, so the run's weights are exactly the ones it started from
        r = CliRunner().invoke(app, base + ["--out", str(run), "--max-steps", "1", "--set", f"train.init_weights={source}",
                                            "--set", "train.lr=0.0"])
        assert r.exit_code == 0, r.output
        got = load_sam(run / "model.safetensors")[0].state_dict()
        assert all(torch.equal(got[k], start[k]) for k in start if "running" not in k and "num_batches" not in k)
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "bad"), "--max-steps", "1",
                                        "--set", f"train.init_weights={first / 'model.safetensors'}",
                                        "--set", "model.descriptor_dim=64"])
    assert r.exit_code == 1 and "does not fit the model" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_kill_9_then_resume_matches_uninterrupted_run(tiny_pairs, tmp_path):
    train, val = tiny_pairs
    steps = ["--max-steps", "10", "--set", "train.val_every=1000"]
    ref = tmp_path / "ref"
    subprocess.run(_train_cmd(train, val, ref, *steps), check=True, capture_output=True, cwd=ROOT)
    crash = tmp_path / "crash"
    proc = subprocess.Popen(_train_cmd(train, val, crash, *steps), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    deadline = time.time() + 120
    while time.time() < deadline:  # kill -9 somewhere after step 5, between or during checkpoints
        if (crash / "metrics.jsonl").is_file() and len(_losses(crash)) >= 5:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(_losses(crash)) < 10, "the run finished before it could be killed"
    subprocess.run(_train_cmd(train, val, crash, "--resume", *steps), check=True, capture_output=True, cwd=ROOT)
    a, b = _losses(ref), _losses(crash)
    assert sorted(a) == sorted(b) == list(range(1, 11))
    for s in a:
        assert a[s] == pytest.approx(b[s], rel=1e-6, abs=1e-7), s


def test_checkpoint_write_failure_keeps_last_good(tiny_pairs, tmp_path, monkeypatch):
    from sam.train import checkpoint

    train, val = tiny_pairs
    run = tmp_path / "run"
    assert CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--out", str(run),
                                    "--max-steps", "2", "--quiet"]).exit_code == 0
    good = load_checkpoint(run / "checkpoint_last.safetensors")["step"]

    def broken_save(tensors, f, *a, **k):
        Path(f).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(safetensors.torch, "save_file", broken_save)
    with pytest.raises(OSError):
        checkpoint.save_checkpoint(run / "checkpoint_last.safetensors", torch.nn.Linear(1, 1), torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1),
                                   torch.optim.lr_scheduler.LambdaLR(torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1), lambda s: 1), 99, 0.0, {})
    monkeypatch.undo()
    assert load_checkpoint(run / "checkpoint_last.safetensors")["step"] == good
    assert not list(run.glob(".checkpoint_last.safetensors.tmp*"))


def test_non_finite_batch_is_skipped(tiny_pairs, tmp_path):
    train, val = tiny_pairs
    poisoned = tmp_path / "poisoned.h5"
    poisoned.write_bytes(train.read_bytes())
    with h5py.File(poisoned, "r+") as f:
        for key in f["pairs"]:
            d = f["pairs"][key]["descriptors0"]
            d[...] = np.full(d.shape, np.nan, d.dtype)
            break
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(poisoned), "--out", str(tmp_path / "run"),
                                 "--quiet", "--set", "train.batch_size=4"])
    assert r.exit_code == 0, r.output
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert any(rec.get("skipped") for rec in records)
    model = load_sam(tmp_path / "run" / "model.safetensors")[0]
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_optimizer_key_chooses_the_optimizer(tiny_pairs, tmp_path):
    from sam.train.loop import Trainer

    train, val = tiny_pairs
    for name, cls in (("adamw", torch.optim.AdamW), ("adam", torch.optim.Adam)):
        cfg = load_config(TINY, [f"data.train={train}", f"train.optimizer={name}"])
        assert type(Trainer(cfg, tmp_path / name, quiet=True).optimizer) is cls
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--out", str(tmp_path / "x"),
                                 "--quiet", "--set", "train.optimizer=lion"])
    assert r.exit_code == 1 and "unknown train.optimizer 'lion'" in r.output and "Traceback" not in r.output


def test_batch_by_part_draws_every_batch_from_one_file(tiny_pairs, tmp_path):
    """Two training files (24 + 8 pairs): with data.batch_by_part every batch of the run, on one process and on
    each of two ranks, holds pairs of one file only, each epoch uses a pair at most once, and the order is a
    function of the step (resume replays it)."""
    from sam.train.loop import BatchOrder

    ends = [24, 32]
    order = BatchOrder(32, 4, seed=3, part_ends=ends)
    assert order.steps_per_epoch == 6 + 2
    for epoch in range(3):
        steps = range(epoch * order.steps_per_epoch, (epoch + 1) * order.steps_per_epoch)
        batches = [order(s) for s in steps]
        assert all(len(b) == 4 and len({i >= 24 for i in b}) == 1 for b in batches)
        flat = [i for b in batches for i in b]
        assert sorted(flat) == list(range(32))  # both sizes are multiples of the batch: every pair once
    assert {i >= 24 for b in (order(s) for s in range(8)) for i in b} == {False, True}
    assert [BatchOrder(32, 4, seed=3, part_ends=ends)(s) for s in (5, 11)] == [order(5), order(11)]
    ranks = [BatchOrder(32, 2, seed=3, rank=r, world=2, part_ends=ends) for r in (0, 1)]
    for s in range(12):
        both = ranks[0](s) + ranks[1](s)
        assert len(set(both)) == 4 and len({i >= 24 for i in both}) == 1
    with pytest.raises(ValueError, match="batch_by_part"):
        BatchOrder(32, 32, seed=0, part_ends=[16, 32])

    train, val = tiny_pairs
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--data", str(val),
                                 "--out", str(tmp_path / "run"), "--max-steps", "8", "--quiet", "--set",
                                 "data.batch_by_part=true", "--set", "train.log_samples=true"])
    assert r.exit_code == 0, r.output
    seen = json.loads((tmp_path / "run" / "samples_rank0.json").read_text())["samples"]
    batches = [seen[k:k + 2] for k in range(0, len(seen), 2)]
    assert len(batches) == 8 and all(len({i >= 24 for i in b}) == 1 for b in batches)


def test_config_overrides():
    cfg = load_config(TINY, ["model.n_layers=3", "train.lr=0.5", "data.val_pairs=null"])
    assert cfg["model"]["n_layers"] == 3 and cfg["train"]["lr"] == 0.5 and cfg["data"]["val_pairs"] is None
    assert parse_override("a.b=[1, 2]") == {"a": {"b": [1, 2]}}
    with pytest.raises(KeyError):
        load_config(TINY, ["model.not_a_key=1"])
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--out", "/tmp/x", "--set", "train.nope=1"])
    assert r.exit_code == 1 and "unknown config key" in r.output
    # 1e-4 is a float (plain YAML 1.1 reads it as text, which reached the optimiser as a string)
    cfg = load_config(TINY, ["train.lr=1e-4", "train.grad_clip=2E0"])
    assert cfg["train"]["lr"] == 1e-4 and isinstance(cfg["train"]["lr"], float) and cfg["train"]["grad_clip"] == 2.0
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--out", "/tmp/x", "--set", "train.lr=fast"])
    assert r.exit_code == 1 and "config key 'train.lr' takes a number, not 'fast'" in r.output
    assert "Traceback" not in r.output


@pytest.mark.slow
def test_ddp_two_gloo_processes(tiny_pairs, tmp_path):
    train, val = tiny_pairs
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
           "-m", "samcli.main", "train", "--config", str(TINY), "--data", str(train), "--out", str(out), "--quiet",
           "--max-steps", "3", "--set", "train.log_samples=true", "--set", "train.num_threads=1"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    ranks = [json.loads((out / f"samples_rank{i}.json").read_text()) for i in (0, 1)]
    s0, s1 = set(ranks[0]["samples"]), set(ranks[1]["samples"])
    assert len(ranks[0]["samples"]) == 3 * 2 and s0.isdisjoint(s1)
    assert ranks[0]["weights_sha256"] == ranks[1]["weights_sha256"]
    assert (out / "model.safetensors").is_file()


def test_resume_takes_the_recipe_from_the_checkpoint_and_threads_from_the_command(tiny_pairs, tmp_path):
    """--resume continues the recorded recipe (an lr given now is ignored) but runs with the command's
    train.num_threads: a property of the machine, e.g. both cores once a run beside it has finished."""
    import yaml

    train, _ = tiny_pairs
    run = tmp_path / "run"
    threads = torch.get_num_threads()  # the in-process runs set it: restored for the tests after this one
    base = ["train", "--config", str(TINY), "--data", str(train), "--out", str(run), "--quiet"]
    assert CliRunner().invoke(app, base + ["--max-steps", "2", "--set", "train.num_threads=1"]).exit_code == 0
    lr = yaml.safe_load((run / "config.yaml").read_text())["train"]["lr"]
    r = CliRunner().invoke(app, base + ["--max-steps", "3", "--resume", "--set", "train.num_threads=2",
                                        "--set", f"train.lr={lr * 10}"])
    assert r.exit_code == 0, r.output
    cfg = yaml.safe_load((run / "config.yaml").read_text())["train"]
    assert cfg["num_threads"] == 2 and cfg["lr"] == lr
    assert load_checkpoint(run / "checkpoint_last.safetensors")["step"] == 3
    torch.set_num_threads(threads)


def test_deep_supervision_trains_the_adaptive_heads(tiny_pairs, tmp_path):
    """model.deep_supervision with adaptive_heads in `samcli train`: finite losses, and the heads, which only their
    own loss reaches, move from their initial values; the run's saved weights keep them."""
    train, _ = tiny_pairs
    run = tmp_path / "deep"
    overrides = ["--set", "model.n_layers=3", "--set", "model.deep_supervision=true", "--set", "model.adaptive_heads=true"]
    base = ["train", "--config", str(TINY), "--data", str(train), "--quiet", "--set", "train.num_threads=1", *overrides]
    r = CliRunner().invoke(app, base + ["--out", str(run), "--max-steps", "4"])
    assert r.exit_code == 0, r.output
    assert len(_losses(run)) == 4 and all(np.isfinite(v) for v in _losses(run).values())
    # lr 0: the same seed's initial weights
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "start"), "--max-steps", "1", "--set", "train.lr=0.0"])
    assert r.exit_code == 0, r.output
    start = load_sam(tmp_path / "start" / "model.safetensors")[0].state_dict()
    trained = load_sam(run / "model.safetensors")[0].state_dict()
    heads = [k for k in trained if k.startswith("adaptive.")]
    assert len(heads) == 8 and all(not torch.equal(trained[k], start[k]) for k in heads)
