"""`samcli release` (sam.release): one file or the uniform average of several of one architecture as released
weights, θ and the description in the metadata, from released weights or a training checkpoint; bad input is one
line on stderr and no file. The adaptive heads option: tests/test_adaptive.py; `samcli lightglue-start`:
tests/test_lightglue_start.py."""
from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from sam import SAM
from sam.io.weights import save_weights
from sam.model import load_sam
from sam.release import average_states
from samcli.main import app

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"
SMALL = {"input_dim": 32, "descriptor_dim": 32, "n_layers": 2, "num_heads": 4}


def _weights(path: Path, seed: int, meta: dict | None = None, **conf) -> Path:
    torch.manual_seed(seed)
    model = SAM({**SMALL, **conf})
    with torch.no_grad():  # zero-initialised parts (the wave encoder, scale_ori) made non-zero, so averages show
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    save_weights(model, path, {"features": "rootsift", **(meta or {})})
    return path


def _release(*args):
    return CliRunner().invoke(app, ["release", *map(str, args)])


def _one_line_error(r, contains: str):
    assert r.exit_code == 1, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and contains in lines[0], r.stderr
    assert "Traceback" not in r.output


def test_release_averages_sets_theta_and_writes_the_description(tmp_path):
    old = {"step": 300, "recipe": "the first file's recipe", "data": "old data", "match_threshold_from": "old",
           "storage": "float16", "val_f1": 61.5}
    a = _weights(tmp_path / "a.safetensors", 0, old)
    b = _weights(tmp_path / "b.safetensors", 1, {"step": 200})
    c = _weights(tmp_path / "c.safetensors", 2)
    out = tmp_path / "rel.safetensors"
    r = _release(a, b, c, "--out", out, "--theta", "0.35", "--recipe", "configs/x.yaml, 300 steps",
                 "--data", "data/x.h5", "--threshold-from", "val sweep")
    assert r.exit_code == 0, r.output
    assert r.stdout.strip() == f"{out}: rootsift features, step 300, the average of 3 weights, θ = 0.35"
    model, meta = load_sam(out)
    states = [load_sam(p)[0].state_dict() for p in (a, b, c)]
    for k, v in model.state_dict().items():  # integer buffers (BatchNorm's num_batches_tracked): the first's
        mean = (states[0][k] + states[1][k] + states[2][k]) / 3 if v.is_floating_point() else states[0][k]
        assert torch.allclose(v, mean, atol=1e-6), k
    assert model.conf["match_threshold"] == 0.35
    # the first file's metadata is kept, its description replaced by this release's
    assert meta["step"] == 300 and meta["val_f1"] == 61.5 and meta["features"] == "rootsift"
    assert (meta["recipe"], meta["data"], meta["match_threshold_from"]) == ("configs/x.yaml, 300 steps", "data/x.h5", "val sweep")
    assert meta["averaged_with"] == [str(b), str(c)] and "storage" not in meta

    # one file, no θ: its own θ; no description given: none written (the source's is not carried over)
    one = tmp_path / "one.safetensors"
    r = _release(a, "--out", one, "--bidirectional")
    assert r.exit_code == 0, r.output
    model, meta = load_sam(one)
    assert model.conf["match_threshold"] == 0.2 and model.conf["bidirectional"] is True
    assert torch.equal(model.state_dict()["layers.0.qkv.weight"], states[0]["layers.0.qkv.weight"])
    assert not {"recipe", "data", "match_threshold_from", "averaged_with"} & set(meta)

    # --storage float16: the shipped files' storage, recorded; the model loads as float32 within float16 rounding
    half = tmp_path / "half.safetensors"
    assert _release(a, "--out", half, "--storage", "float16").exit_code == 0
    model, meta = load_sam(half)
    assert meta["storage"] == "float16" and half.stat().st_size < 0.6 * one.stat().st_size
    w = model.state_dict()["layers.0.qkv.weight"]
    assert w.dtype == torch.float32 and torch.allclose(w, states[0]["layers.0.qkv.weight"], rtol=1e-3, atol=1e-4)


def test_average_counts_missing_scale_ori_as_zeros_and_refuses_other_architectures(tmp_path):
    with_so = load_sam(_weights(tmp_path / "so.safetensors", 0, scale_ori=True))[0].state_dict()
    without = load_sam(_weights(tmp_path / "plain.safetensors", 1))[0].state_dict()
    avg = average_states([with_so, without])
    so_keys = [k for k in with_so if ".scale_ori." in k]
    assert so_keys and set(avg) == set(with_so)
    assert all(torch.allclose(avg[k], with_so[k] / 2) for k in so_keys)
    assert all(torch.allclose(avg[k], (with_so[k] + without[k]) / 2) for k in without if without[k].is_floating_point())

    deeper = _weights(tmp_path / "deeper.safetensors", 2, n_layers=3)
    out = tmp_path / "out.safetensors"
    _one_line_error(_release(tmp_path / "plain.safetensors", deeper, "--out", out),
                    f"{deeper} is not of the architecture of {tmp_path / 'plain.safetensors'}: 0 tensors missing")
    # the first without scale_ori, the second with it: tensors the first lacks are not averaged away silently
    _one_line_error(_release(tmp_path / "plain.safetensors", tmp_path / "so.safetensors", "--out", out), "unexpected")
    assert not out.exists()


def test_release_of_a_training_checkpoint(tiny_pairs, tmp_path):
    """A checkpoint's step is its own and its features are read from its training data (RootSIFT here), or named
    with --features when that file is not here."""
    from sam.train.checkpoint import load_checkpoint, write_checkpoint

    train, _ = tiny_pairs
    run = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--out", str(run),
                                 "--max-steps", "2", "--quiet", "--set", "train.num_threads=1"])
    assert r.exit_code == 0, r.output
    ckpt = run / "checkpoint_last.safetensors"
    out = tmp_path / "ck.safetensors"
    r = _release(ckpt, ckpt, "--out", out, "--theta", "0.1")
    assert r.exit_code == 0, r.output
    model, meta = load_sam(out)
    state = load_checkpoint(ckpt)
    assert meta["step"] == 2 and meta["features"] == "rootsift" and model.conf["match_threshold"] == 0.1
    assert all(torch.allclose(model.state_dict()[k], v) for k, v in state["model"].items())

    state["config"]["data"]["train"] = str(tmp_path / "gone.h5")  # a checkpoint copied to another machine
    moved = tmp_path / "moved" / "checkpoint_last.safetensors"
    moved.parent.mkdir()
    write_checkpoint(moved, state)
    _one_line_error(_release(moved, "--out", out), "whose features are read from its training data")
    r = _release(moved, "--out", tmp_path / "named.safetensors", "--features", "sift")
    assert r.exit_code == 0, r.output
    assert load_sam(tmp_path / "named.safetensors")[1]["features"] == "sift"


@pytest.mark.parametrize("case", ["missing", "pickle", "not weights", "out suffix", "out is an input", "theta",
                                  "storage"])
def test_release_bad_input_is_one_line_and_no_file(tmp_path, case):
    a = _weights(tmp_path / "a.safetensors", 0)
    out = tmp_path / "out.safetensors"
    (tmp_path / "w.pt").write_bytes(pickle.dumps({"w": [1.0]}))
    (tmp_path / "text.safetensors").write_text("not weights")
    args, contains = {
        "missing": ([tmp_path / "nope.safetensors", "--out", out], "weights not found"),
        "pickle": ([a, tmp_path / "w.pt", "--out", out], "pickle"),
        "not weights": ([tmp_path / "text.safetensors", "--out", out], "corrupt or unreadable"),
        "out suffix": ([a, "--out", tmp_path / "out.pt"], "--out must end in .safetensors"),
        "out is an input": ([a, "--out", a], "is one of the weights released"),
        "theta": ([a, "--out", out, "--theta", "1.5"], ""),
        "storage": ([a, "--out", out, "--storage", "int4"], "unknown storage 'int4'"),
    }[case]
    r = _release(*args)
    if case == "theta":  # typer's own range check: a usage error, exit 2
        assert r.exit_code == 2 and "Traceback" not in r.output and "Invalid value" in r.output
    else:
        _one_line_error(r, contains)
    assert not out.exists() and not (tmp_path / "out.pt").exists()
