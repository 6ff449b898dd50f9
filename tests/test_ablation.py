"""Ablation (Tables 3-5): a 2-3 step budget on a tiny h5, the tables, skipping finished variants, resuming."""
import json

import pytest
import yaml
from typer.testing import CliRunner

from eval_fixtures import make_pairs
from sam.eval import ablation as abl
from sam.train.checkpoint import load_checkpoint
from samcli.main import app

runner = CliRunner()

TINY = {
    "budget_steps": 2,
    "eval": {"batch_size": 4},
    "base": {"model": {"input_dim": 128, "descriptor_dim": 32, "n_layers": 1, "num_heads": 2,
                       "sinkhorn_iterations": 5, "nn_init": True},
             "train": {"batch_size": 2, "lr": 1e-3, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 1}},
}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("abl")
    train = make_pairs(d, "train.h5", seeds=[21, 22], num_pairs=4, num_keypoints=64)
    val = make_pairs(d, "val.h5", seeds=[23], num_pairs=2, num_keypoints=64, pair_seed=1)
    cfg = d / "ablation.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    return train, val, cfg


def test_help_lists_every_variant():
    r = runner.invoke(app, ["ablation", "--help"])
    assert r.exit_code == 0
    text = " ".join(r.stdout.split())
    for name, (overrides, _) in abl.VARIANTS.items():
        assert name in text
        for key, value in overrides.items():
            assert f"{key}={str(value).lower()}" in text


def test_shipped_config_loads():
    cfg = abl.load_ablation_config("configs/ablation.yaml")
    assert cfg["variants"] == list(abl.VARIANTS)
    assert cfg["base"]["model"]["descriptor_dim"] == 64 and cfg["base"]["model"]["n_layers"] == 3
    c = abl.variant_config(cfg["base"], "soft_assignment", "train.h5", 7)
    assert c["model"]["hard_assignment"] is False and c["train"]["max_steps"] == 7 == c["train"]["schedule_steps"]
    assert abl.variant_config(cfg["base"], "no_group_score", "t.h5", 7)["model"]["group_score"] is False


def test_ablation_tables_and_skip(data, tmp_path):
    train, val, cfg = data
    out = tmp_path / "abl"
    args = ["ablation", "--config", str(cfg), "--data", str(train), "--val", str(val), "--out", str(out), "--quiet",
            "--only", "full", "--only", "no_group_score"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    for title in ("Table 3: group token", "Table 4: token grouping module", "Table 5: multi-level score"):
        assert title in r.stdout
    assert "(i) w/o group-level score" in r.stdout and "(iii) selection" in r.stdout
    rep = json.loads((out / "ablation.json").read_text())
    assert rep["status"] == {"full": "trained", "no_group_score": "trained"}
    assert [t["name"] for t in rep["tables"]] == ["table3", "table4", "table5"]
    assert [row["variant"] for row in rep["tables"][2]["rows"]] == ["no_group_score", "full"]
    assert [row["variant"] for row in rep["tables"][0]["rows"]] == ["full"]  # only the variants that were run
    for name in ("full", "no_group_score"):
        res = rep["variants"][name]
        assert res["steps"] == 2 and 0 <= res["summary"]["f1"] <= 100
        assert (out / name / "model.safetensors").is_file() and (out / name / "eval_homography.json").is_file()
    spec = json.loads((out / "no_group_score" / "ablation_spec.json").read_text())
    assert spec["config"]["model"]["group_score"] is False and spec["config"]["train"]["max_steps"] == 2
    assert json.loads((out / "no_group_score" / "eval_homography.json").read_text())["matcher"] == "sam-nogroup"

    weights = out / "full" / "model.safetensors"
    before = weights.stat().st_mtime_ns
    r = runner.invoke(app, args[:-2])  # a finished variant is skipped
    assert r.exit_code == 0, r.output
    assert "full: finished earlier, skipped" in r.stdout
    assert weights.stat().st_mtime_ns == before
    rep2 = json.loads((out / "ablation.json").read_text())
    assert rep2["status"] == {"full": "skipped", "no_group_score": "earlier"}
    assert rep2["variants"]["full"]["summary"] == rep["variants"]["full"]["summary"]

    r = runner.invoke(app, args[:-4] + ["--budget-steps", "3"])  # other settings, same folder: refused
    assert r.exit_code == 1 and "other settings" in r.stderr


def test_unfinished_variant_resumes(data, tmp_path, monkeypatch):
    from sam.train.loop import Trainer

    train, val, cfg = data
    out = tmp_path / "abl"
    acfg = abl.load_ablation_config(cfg)
    original = Trainer.train_step

    def crash_at_step_2(self, step):
        if step == 2:
            raise RuntimeError("power cut")
        return original(self, step)

    monkeypatch.setattr(Trainer, "train_step", crash_at_step_2)
    with pytest.raises(RuntimeError, match="power cut"):
        abl.run_ablation(acfg, train, val, out, budget_steps=3, only=["learnable_tokens"], log=lambda m: None)
    ckpt = load_checkpoint(out / "learnable_tokens" / "checkpoint_last.safetensors")
    assert ckpt["step"] == 2 and not (out / "learnable_tokens" / "result.json").exists()

    monkeypatch.setattr(Trainer, "train_step", original)
    logs = []
    rep = abl.run_ablation(acfg, train, val, out, budget_steps=3, only=["learnable_tokens"], log=logs.append)
    assert rep["status"] == {"learnable_tokens": "resumed"}
    assert any("learnable_tokens: resuming" in m for m in logs)
    res = rep["variants"]["learnable_tokens"]
    assert res["resumed"] is True and res["steps"] == 3
    steps = [json.loads(line)["step"] for line in (out / "learnable_tokens" / "metrics.jsonl").read_text().splitlines()]
    assert steps[0] == 1 and steps[-1] == 3 and len(steps) == len(set(steps))  # first session's log kept, no replays
    assert [t["rows"][0]["variant"] for t in rep["tables"]] == ["learnable_tokens"]


def test_ablation_input_errors(data, tmp_path):
    train, val, cfg = data
    r = runner.invoke(app, ["ablation", "--config", str(cfg), "--data", str(train), "--val", str(train), "--out", str(tmp_path)])
    assert r.exit_code == 1 and "same file" in r.stderr
    r = runner.invoke(app, ["ablation", "--config", str(cfg), "--data", str(train), "--val", str(val), "--only", "bogus",
                            "--out", str(tmp_path)])
    assert r.exit_code == 1 and "unknown ablation variant" in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("budget_step: 3\n")
    r = runner.invoke(app, ["ablation", "--config", str(bad), "--data", str(train), "--val", str(val), "--out", str(tmp_path)])
    assert r.exit_code == 1 and "budget_step" in r.stderr
