"""Cooperative cancellation (sam.cancel): a stop request whose exception was lost still stops the work, commits
no output and exits 143 — the lost-SIGTERM case of the reliability tests made deterministic."""
import pytest
from typer.testing import CliRunner

from sam import cancel
from sam.data import prepare
from sam.io.atomic import write_text_atomic
from samcli.main import app

from test_train import TINY


@pytest.fixture(autouse=True)
def clean_flag():
    cancel.reset_cancel()
    yield
    cancel.reset_cancel()


def test_no_atomic_write_commits_after_a_request(tmp_path):
    write_text_atomic(tmp_path / "a.txt", "old")
    cancel.request_cancel()
    with pytest.raises(cancel.Cancelled):
        write_text_atomic(tmp_path / "a.txt", "new")
    assert (tmp_path / "a.txt").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_prepare_stops_between_pairs_when_the_signal_exception_is_lost(photo_dir, tmp_path, monkeypatch):
    made = []
    original = prepare._make_one

    def make_then_swallow_sigterm(task):
        made.append(task)
        if len(made) == 3:
            cancel.request_cancel()  # what the SIGTERM handler does before its exception is swallowed
        return original(task)

    monkeypatch.setattr(prepare, "_make_one", make_then_swallow_sigterm)
    r = CliRunner().invoke(app, ["prepare", "homography", "--images", str(photo_dir), "--out", str(tmp_path / "t.h5"),
                                 "--num-pairs", "20", "--min-texture", "10"])
    assert r.exit_code == 143 and "terminated" in r.output and "Traceback" not in r.output
    assert len(made) == 3, "no pair is made after the request"
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_training_stops_between_steps_and_keeps_its_checkpoint(tiny_pairs, tmp_path, monkeypatch):
    from sam.train.checkpoint import load_checkpoint
    from sam.train.loop import Trainer

    train, val = tiny_pairs
    run = tmp_path / "run"
    base = ["train", "--config", str(TINY), "--data", str(train), "--out", str(run), "--quiet",
            "--set", "train.checkpoint_every=2", "--set", "train.val_every=1000"]
    original = Trainer.train_step

    def step_then_swallow_sigterm(self, step):
        loss = original(self, step)
        if step == 4:  # during step 5
            cancel.request_cancel()
        return loss

    monkeypatch.setattr(Trainer, "train_step", step_then_swallow_sigterm)
    r = CliRunner().invoke(app, base + ["--max-steps", "10"])
    assert r.exit_code == 143 and "terminated" in r.output
    assert load_checkpoint(run / "checkpoint_last.safetensors")["step"] == 4  # written before the request
    assert not (run / "model.safetensors").exists()
    cancel.reset_cancel()
    monkeypatch.undo()
    r = CliRunner().invoke(app, base + ["--max-steps", "10", "--resume"])
    assert r.exit_code == 0, r.output
    assert load_checkpoint(run / "checkpoint_last.safetensors")["step"] == 10


def test_a_signal_exception_turned_into_another_still_ends_as_terminated(photo_dir, tmp_path, monkeypatch):
    """SIGTERM inside h5py's attribute write reaches Python in a logging callback of its Cython code, which turns
    the handler's exception into a TypeError: the stop request still ends the command as 'terminated', exit 143,
    one line, and no output file or temporary is left."""
    def write_then_fail_as_h5py_does(*args, **kwargs):
        cancel.request_cancel()
        raise TypeError("Operation not defined for data type class")

    monkeypatch.setattr(prepare, "write_pairs", write_then_fail_as_h5py_does)
    r = CliRunner().invoke(app, ["prepare", "homography", "--images", str(photo_dir), "--out", str(tmp_path / "t.h5"),
                                 "--num-pairs", "20", "--min-texture", "10"])
    assert r.exit_code == 143 and r.output.strip() == "terminated", r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    cancel.reset_cancel()  # without a stop request the same TypeError is a bug: it keeps its traceback

    def fail_as_h5py_does(*args, **kwargs):
        raise TypeError("Operation not defined for data type class")

    monkeypatch.setattr(prepare, "write_pairs", fail_as_h5py_does)
    r = CliRunner().invoke(app, ["prepare", "homography", "--images", str(photo_dir), "--out", str(tmp_path / "t.h5"),
                                 "--num-pairs", "20", "--min-texture", "10"])
    assert r.exit_code == 1 and isinstance(r.exception, TypeError)
