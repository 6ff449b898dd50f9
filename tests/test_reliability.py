"""Bad input everywhere: every CLI command and the app answer with one line on stderr and a non-zero exit,
never a traceback, and write nothing partial; weights are only ever read as safetensors (pickles refused);
an interrupted `samcli prepare homography` leaves no output and a rerun completes.

Kill -9 + --resume of training and a failing checkpoint write are in test_train.py; interrupted
match-pairs runs in test_match_pairs.py; the model's NaN-freedom in test_properties.py.
"""
from __future__ import annotations

import collections
import json
import os
import pickle
import shutil
import signal
import struct
import subprocess
import sys
import time
import warnings
import zlib
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from sam import SAM
from sam.io.atomic import atomic_output, remove_stale_temporaries
from sam.io.images import MAX_PIXELS, ImageError, decode_image, header_size, read_image
from sam.io.weights import read_weights, save_weights
from sam.model import load_sam
from samcli.main import app

ROOT = Path(__file__).resolve().parents[1]
from conftest import textured_photo


class Exploit:
    """A pickle that would create a marker file when unpickled (it must never be)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def tiny_model(input_dim=128, **kw) -> SAM:
    torch.manual_seed(0)
    return SAM(input_dim=input_dim, descriptor_dim=32, n_layers=1, num_heads=2, sinkhorn_iterations=10, **kw)


def _png_header_only(path: Path, w: int, h: int):
    """A PNG whose header announces w x h pixels, with no image data (a decompression-bomb stand-in)."""
    ihdr = struct.pack(">II5B", w, h, 8, 0, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk + b"\0" * 64)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    f = {"dir": d, "marker": d / "exploited"}
    # images
    imgs = d / "imgs"
    imgs.mkdir()
    photo = textured_photo(3, (320, 240))
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(imgs / name), photo)
    png, jpg = cv2.imencode(".png", photo)[1].tobytes(), cv2.imencode(".jpg", photo)[1].tobytes()
    f["a"], f["b"] = imgs / "a.png", imgs / "b.png"
    (imgs / "trunc.png").write_bytes(png[: len(png) // 2])
    f["trunc_png"] = imgs / "trunc.png"
    f["trunc_jpg"] = d / "trunc.jpg"
    f["trunc_jpg"].write_bytes(jpg[: len(jpg) // 2])
    f["text_png"] = d / "notes.png"
    f["text_png"].write_text("this is not a picture\n")
    f["empty_png"] = d / "empty.png"
    f["empty_png"].write_bytes(b"")
    f["one_px"] = d / "one.png"
    cv2.imwrite(str(f["one_px"]), np.zeros((1, 1), np.uint8))
    f["black"] = d / "black.png"
    cv2.imwrite(str(f["black"]), np.zeros((240, 320), np.uint8))
    f["bomb"] = d / "bomb.png"
    _png_header_only(f["bomb"], 40000, 40000)
    # weights
    f["w"] = d / "w.safetensors"
    save_weights(tiny_model(), f["w"], {"features": "rootsift"})
    f["w64"] = d / "w64.safetensors"
    save_weights(tiny_model(64), f["w64"], {"features": "rootsift"})
    f["w_pt"] = d / "w.pt"
    torch.save(tiny_model().state_dict(), f["w_pt"])
    f["w_pickle"] = d / "renamed.safetensors"
    f["w_pickle"].write_bytes(f["w_pt"].read_bytes())
    f["w_exploit"] = d / "exploit.safetensors"
    f["w_exploit"].write_bytes(pickle.dumps(Exploit(f["marker"]), protocol=2))
    raw = f["w"].read_bytes()
    f["w_trunc"] = d / "trunc.safetensors"
    f["w_trunc"].write_bytes(raw[: len(raw) // 2])
    f["w_garbage"] = d / "garbage.safetensors"
    f["w_garbage"].write_bytes(b"not weights at all " * 20)
    from safetensors.torch import save_file

    f["w_foreign"] = d / "lightglue.safetensors"
    save_file({"x": torch.zeros(3)}, str(f["w_foreign"]), metadata={"format": "pt"})
    f["w_misfit"] = d / "misfit.safetensors"  # the config says 2 layers, the tensors are of 1
    m = tiny_model()
    m.conf = {**m.conf, "n_layers": 2}
    save_weights(m, f["w_misfit"], {"features": "rootsift"})
    # pairs and h5 files
    (d / "empty_pairs.txt").write_text("")
    (d / "comment_pairs.txt").write_text("# nothing here\n\n")
    (d / "pairs.txt").write_text("a.png b.png\n")
    (d / "pairs_missing.txt").write_text("a.png gone.png\nb.png also_gone.png\n")
    (d / "pairs_trunc.txt").write_text("a.png trunc.png\n")
    f["h5_trunc"] = d / "trunc.h5"
    with h5py.File(f["h5_trunc"], "w") as h:
        h.create_dataset("x", data=np.zeros(10000))
    f["h5_trunc"].write_bytes(f["h5_trunc"].read_bytes()[:3000])
    f["h5_text"] = d / "foreign.h5"
    f["h5_text"].write_text("hello\n")
    f["h5_other"] = d / "other.h5"
    with h5py.File(f["h5_other"], "w") as h:
        h.create_dataset("x", data=np.zeros(3))
    f["feat64"] = d / "feat64.h5"
    with h5py.File(f["feat64"], "w") as h:
        for n in ("a.png", "b.png"):
            g = h.create_group(n)
            g["keypoints"], g["descriptors"] = np.zeros((5, 2), np.float32), np.zeros((64, 5), np.float32)
            g["scores"], g["image_size"] = np.ones(5, np.float32), np.array([320, 240])
    from sam.data.homography import HomographyConfig
    from sam.data.prepare import write_pairs

    f["pairs_h5"] = d / "pairs.h5"
    write_pairs(f["pairs_h5"], [f["a"]], 2, 32, "rootsift", HomographyConfig(), seed=0)
    f["pose_missing"] = d / "pose_pairs.txt"
    eye = " ".join(map(str, np.eye(3).ravel()))
    f["pose_missing"].write_text(f"gone0.png gone1.png 0 0 {eye} {eye} {' '.join(map(str, np.eye(4).ravel()))}\n")
    (d / "badimgs").mkdir()
    for name in ("x.png", "y.jpg"):
        (d / "badimgs" / name).write_bytes(png[:100])
    (d / "ckpt_run").mkdir()
    for name in ("checkpoint_last.pt", "checkpoint_last.safetensors"):  # an old-style one, and one under the new name
        with open(d / "ckpt_run" / name, "wb") as fh:
            pickle.dump({"step": Exploit(f["marker"])}, fh)
    return f


def invoke(args, capfd):
    """CliRunner result plus what native code wrote to the real stderr (CliRunner cannot see that) and the
    Python warnings raised, which a real process would print on stderr."""
    capfd.readouterr()
    with warnings.catch_warnings(record=True) as caught:  # a warning would be one more line on stderr
        warnings.simplefilter("always")
        result = CliRunner().invoke(app, [str(a) for a in args])
    native = capfd.readouterr().err
    return result, native + "".join(f"{w.category.__name__}: {w.message}\n" for w in caught)


def assert_one_line_error(result, native_err: str, contains: str):
    assert result.exit_code not in (0, None), result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and contains in lines[0], lines[0]
    assert native_err.strip() == "", f"more on stderr: {native_err!r}"


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*"))


# ------------------------------------------------------------------------------ one line, no output
def cli_cases(f):
    d = f["dir"]
    W = ["--weights", f["w"]]
    out = ["--out", d / "out" / "match.png", "--save", d / "out" / "match.npz"]
    match = lambda i0, i1, *extra: ["match", i0, i1, *out, *(extra or W)]
    mp = lambda pairs, *extra, feats=None, matches=None: [
        "match-pairs", d / pairs, "--image-dir", d / "imgs", "--features", feats or d / "out" / "f.h5",
        "--matches", matches or d / "out" / "m.h5", *(extra or W)]
    ev = lambda data, *extra: ["eval", "homography", "--data", data, "--out", d / "out" / "e.json", *(extra or W)]
    return {
        "match/missing image": (match(d / "missing.png", f["a"]), "image not found"),
        "match/truncated png": (match(f["trunc_png"], f["a"]), "not a readable image"),
        "match/truncated jpg": (match(f["a"], f["trunc_jpg"]), "not a readable image"),
        "match/text as png": (match(f["text_png"], f["a"]), "not a readable image"),
        "match/empty file": (match(f["empty_png"], f["a"]), "empty file"),
        "match/1x1 image": (match(f["one_px"], f["a"]), "too small"),
        "match/decompression bomb": (match(f["bomb"], f["a"]), "image too large: 40000x40000"),
        "match/folder as image": (match(d / "imgs", f["a"]), "image not found"),
        "match/pickle renamed": (match(f["a"], f["b"], "--weights", f["w_pickle"]), "pickle"),
        "match/torch .pt": (match(f["a"], f["b"], "--weights", f["w_pt"]), "only safetensors"),
        "match/exploit pickle": (match(f["a"], f["b"], "--weights", f["w_exploit"]), "pickle"),
        "match/truncated weights": (match(f["a"], f["b"], "--weights", f["w_trunc"]), "corrupt"),
        "match/garbage weights": (match(f["a"], f["b"], "--weights", f["w_garbage"]), "corrupt"),
        "match/other model's weights": (match(f["a"], f["b"], "--weights", f["w_foreign"]), "holds no SAM model"),
        "match/weights not fitting config": (match(f["a"], f["b"], "--weights", f["w_misfit"]), "do not fit"),
        "match/descriptor dim of weights": (match(f["a"], f["b"], "--weights", f["w64"]), "rootsift gives 128-d descriptors but the model of w64.safetensors takes 64-d"),
        "match/missing weights": (match(f["a"], f["b"], "--weights", d / "none.safetensors"), "weights not found"),
        "match/bad picture extension": (["match", f["a"], f["b"], "--out", d / "out" / "m.xyz", *W], "--out must be a picture"),
        "match-pairs/missing pairs file": (mp("nope.txt"), "pairs file not found"),
        "match-pairs/empty pairs file": (mp("empty_pairs.txt"), "holds no pairs"),
        "match-pairs/only comments": (mp("comment_pairs.txt"), "holds no pairs"),
        "match-pairs/missing images": (mp("pairs_missing.txt"), "2 image(s) named in"),
        "match-pairs/truncated features h5": (mp("pairs.txt", feats=f["h5_trunc"]), "not a readable HDF5"),
        "match-pairs/foreign matches h5": (mp("pairs.txt", matches=f["h5_text"]), "not a readable HDF5"),
        "match-pairs/64-d features for 128-d weights": (mp("pairs.txt", feats=f["feat64"]), "64-d descriptors"),
        "match-pairs/pickle weights": (mp("pairs.txt", "--weights", f["w_pickle"]), "pickle"),
        "prepare homography/missing folder": (["prepare", "homography", "--images", d / "nope", "--out", d / "out" / "p.h5"], "not found"),
        "prepare homography/only broken images": (["prepare", "homography", "--images", d / "badimgs", "--out", d / "out" / "p.h5"],
                                                  "none of the 2 images is readable"),
        "prepare megadepth/missing root": (["prepare", "megadepth", "--root", d / "nope", "--out", d / "out" / "md.npz"], "not found"),
        "prepare synthetic-scene/out is a file": (["prepare", "synthetic-scene", "--out", f["a"]], "is a file: give a folder"),
        "eval homography/missing h5": (ev(d / "nope.h5"), "not found"),
        "eval homography/truncated h5": (ev(f["h5_trunc"]), "not a readable h5"),
        "eval homography/foreign h5": (ev(f["h5_text"]), "not a readable h5"),
        "eval homography/h5 of another schema": (ev(f["h5_other"]), "not a SAM pair file"),
        "eval homography/descriptor dim of weights": (ev(f["pairs_h5"], "--weights", f["w64"]), "128-d descriptors"),
        "eval homography/pickle weights": (ev(f["pairs_h5"], "--weights", f["w_pickle"]), "pickle"),
        "eval hpatches/missing root": (["eval", "hpatches", "--root", d / "nope", "--out", d / "out" / "h.json", *W], "not found"),
        "eval pose/empty pairs file": (["eval", "pose", "--pairs", d / "empty_pairs.txt", "--image-dir", d / "imgs",
                                        "--out", d / "out" / "p.json", *W], "holds no pairs"),
        "eval pose/missing images": (["eval", "pose", "--pairs", f["pose_missing"], "--image-dir", d / "imgs",
                                      "--out", d / "out" / "p.json", *W], "no pair could be evaluated"),
        "eval efficiency/corrupt weights": (["eval", "efficiency", "--weights", f["w_trunc"], "--keypoints", "8",
                                             "--out", d / "out" / "eff.json"], "corrupt"),
        "train/missing config": (["train", "--config", d / "nope.yaml", "--out", d / "out" / "run"], "config not found"),
        "train/truncated data": (["train", "--config", ROOT / "configs" / "homography.yaml", "--data", f["h5_trunc"],
                                  "--val", f["pairs_h5"], "--out", d / "out" / "run"], "not a readable h5"),
        "train/h5 of another schema": (["train", "--config", ROOT / "configs" / "homography.yaml", "--data", f["h5_other"],
                                        "--out", d / "out" / "run"], "not a SAM pair file"),
        "train/resume from a pickle exploit": (["train", "--config", ROOT / "configs" / "homography.yaml", "--data", f["pairs_h5"],
                                                "--out", d / "ckpt_run", "--resume"], "unreadable checkpoint"),
        "ablation/truncated data": (["ablation", "--data", f["h5_trunc"], "--val", f["pairs_h5"], "--out", d / "out" / "abl",
                                     "--budget-steps", "1"], "not a readable h5"),
        "bench/bad keypoints": (["bench", "--keypoints", "many"], "comma-separated integers"),
        "release/pickle weights": (["release", f["w"], f["w_pickle"], "--out", d / "out" / "r.safetensors"], "pickle"),
        "release/weights of another architecture": (["release", f["w"], f["w64"], "--out", d / "out" / "r.safetensors"],
                                                    "is not of the architecture of"),
        "lightglue-start/out not safetensors": (["lightglue-start", "--dustbin", "7", "--out", d / "out" / "s.pt"],
                                                "--out must end in .safetensors"),
        "eval compare/missing report": (["eval", "compare", d / "nope.json", f["a"]], "report not found"),
        "eval compare/not a report": (["eval", "compare", f["a"], f["a"]], "not a JSON report"),
    }


CASE_IDS = list(cli_cases(collections.defaultdict(lambda: Path("/x"))))


@pytest.mark.parametrize("case", CASE_IDS)
def test_cli_bad_input_one_line_no_output(files, case, capfd):
    args, expected = cli_cases(files)[case]
    shutil.rmtree(files["dir"] / "out", ignore_errors=True)
    (files["dir"] / "out").mkdir()
    result, native = invoke(args, capfd)
    assert_one_line_error(result, native, expected)
    assert leftovers(files["dir"] / "out") == [], "a failed command left output behind"
    assert not list(files["dir"].glob(".*.tmp-*"))
    assert not files["marker"].exists(), "a pickle ran code"


def test_real_process_stderr_is_one_line(files):
    """Through a real process: the native decoder's own message (libpng) ends up inside the one line."""
    proc = subprocess.run([sys.executable, "-m", "samcli.main", "match", str(files["trunc_png"]), str(files["a"]),
                           "--weights", str(files["w"])], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 1 and "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: not a readable image:"), proc.stderr
    assert "PNG input buffer is incomplete" in lines[0]  # the decoder's reason, kept
    assert proc.stdout == ""


# ------------------------------------------------------------------------------ accepted with a notice
def test_all_black_image_zero_matches_exit_0(files, capfd, tmp_path):
    out, save = tmp_path / "m.png", tmp_path / "m.npz"
    result, native = invoke(["match", files["black"], files["a"], "--weights", files["w"], "--out", out, "--save", save], capfd)
    assert result.exit_code == 0, result.output
    assert result.stderr.strip().splitlines() == ["notice: no keypoints found in image 0: nothing to match"]
    assert native == ""
    with np.load(save) as z:
        assert z["keypoints0"].shape == (0, 2) and z["matches"].shape == (0, 2) and len(z["keypoints1"]) > 0
    assert cv2.imread(str(out)) is not None


def test_huge_image_is_decoded_reduced_and_matched_in_original_pixels(files, capfd, tmp_path):
    big = tmp_path / "huge.jpg"
    small = textured_photo(5, (1200, 900))
    cv2.imwrite(str(big), cv2.resize(small, (12000, 9000), interpolation=cv2.INTER_NEAREST), [cv2.IMWRITE_JPEG_QUALITY, 70])
    assert 12000 * 9000 > 64e6  # over what read_image used to refuse
    img, size = decode_image(big)
    assert size == (12000, 9000) and img.shape == (4500, 6000)  # IMREAD_REDUCED_GRAYSCALE_2
    save = tmp_path / "m.json"
    result, native = invoke(["match", big, files["a"], "--weights", files["w"], "--save", save, "--max-keypoints", "256"], capfd)
    assert result.exit_code == 0, result.output
    assert result.stderr.strip().splitlines() == ["notice: image of 12000x9000 resized to 1600x1200 for matching"]  # SIFT's matching size
    doc = json.loads(save.read_text())
    k0 = np.array(doc["keypoints0"])
    assert doc["image_size0"] == [12000, 9000]
    assert k0[:, 0].max() > 6000 and k0[:, 1].max() > 4500 and k0.max() < 12000  # original pixels, not reduced ones


def test_image_limits_and_headers(tmp_path):
    p = tmp_path / "x.png"
    _png_header_only(p, 17000, 16000)
    assert header_size(p.read_bytes()) == (17000, 16000)
    with pytest.raises(ImageError, match="image too large: 17000x16000"):
        read_image(p)
    assert 17000 * 16000 > MAX_PIXELS
    jpg = tmp_path / "x.jpg"
    cv2.imwrite(str(jpg), np.zeros((30, 50), np.uint8))
    assert header_size(jpg.read_bytes()) == (50, 30)
    assert header_size(b"GIF89a....") is None
    gray = read_image(jpg)
    assert gray.shape == (30, 50) and decode_image(jpg)[1] == (50, 30)


# ------------------------------------------------------------------------------ weights and pickles
def test_safetensors_whose_header_length_looks_like_a_pickle_opcode(tmp_path):
    """A safetensors file starts with its header length (8 bytes, little-endian): a length of 0x0480 makes
    it start with 0x80 0x04, pickle's PROTO 4 opcode. It is still safetensors and must be read as such."""
    from safetensors.torch import save_file

    conf = tiny_model().conf
    p = tmp_path / "w.safetensors"
    for pad in range(2000):
        save_file({"x": torch.zeros(2)}, str(p), metadata={"format": "sam-matcher", "config": json.dumps(conf), "pad": "x" * pad})
        head = p.read_bytes()[:2]
        if head[0] == 0x80 and head[1] in (2, 3, 4, 5):  # header of 0x280, 0x380, 0x480 or 0x580 bytes
            break
    else:
        pytest.fail("no padding gave a header length that starts like a pickle")
    state, meta = read_weights(p)
    assert set(state) == {"x"} and len(meta["pad"]) == pad
    with pytest.raises(ValueError, match="do not fit"):  # read as safetensors, refused for its tensors only
        load_sam(p)


def test_pickles_never_run(files, tmp_path):
    for path in (files["w_exploit"], files["w_pickle"], files["w_pt"]):
        with pytest.raises(ValueError, match="pickle"):
            load_sam(path)
    from sam.features.superpoint import load_superpoint_state
    from sam.train.checkpoint import load_checkpoint

    with pytest.raises(ValueError):
        load_superpoint_state(files["w_exploit"])
    with pytest.raises(ValueError, match="pickled checkpoint of an older version: only safetensors checkpoints are read"):
        load_checkpoint(files["dir"] / "ckpt_run" / "checkpoint_last.pt")
    with pytest.raises(ValueError, match="unreadable checkpoint .* pickle"):
        load_checkpoint(files["dir"] / "ckpt_run" / "checkpoint_last.safetensors")
    assert not files["marker"].exists()


# ------------------------------------------------------------------------------ the app
def test_app_handler_bad_images_and_weights(files):
    gr = pytest.importorskip("gradio")
    from sam.webapp import run_match

    for path, expected in ((files["trunc_png"], "not a readable image: trunc.png"), (files["bomb"], "image too large"),
                           (files["empty_png"], "empty file")):
        with pytest.raises(gr.Error, match=expected):
            run_match(str(path), str(files["a"]), weights=files["w"])
    with pytest.raises(gr.Error, match="too small"):
        run_match(str(files["one_px"]), str(files["a"]), weights=files["w"])
    for weights, expected in ((files["w_pickle"], "pickle"), (files["w_misfit"], "do not fit"), (files["w64"], "64-d")):
        with pytest.raises(gr.Error, match=expected):
            run_match(str(files["a"]), str(files["b"]), weights=weights)
    assert not files["marker"].exists()


def test_app_refuses_pickle_weights_at_start(files):
    pytest.importorskip("gradio")
    proc = subprocess.run([sys.executable, str(ROOT / "app.py"), "--port", "0", "--weights", str(files["w_exploit"])],
                          capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "GRADIO_ANALYTICS_ENABLED": "False", "OMP_NUM_THREADS": "1"})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and "pickle" in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert not files["marker"].exists()


# ------------------------------------------------------------------------------ interrupted prepare
def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    target = tmp_path / "data.h5"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale, live = tmp_path / f".data.h5.tmp-{dead.pid}", tmp_path / f".data.h5.tmp-{os.getppid()}"
    other = tmp_path / f".other.h5.tmp-{dead.pid}"
    for p in (stale, live, other):
        p.write_bytes(b"partial")
    assert remove_stale_temporaries(target) == [stale]
    assert live.exists() and other.exists()
    with atomic_output(tmp_path / "other.h5") as tmp:
        tmp.write_bytes(b"done")
    assert not other.exists() and (tmp_path / "other.h5").read_bytes() == b"done"


def _prepare_cmd(photo_dir, out: Path, num_pairs: int):
    return [sys.executable, "-m", "samcli.main", "prepare", "homography", "--images", str(photo_dir), "--out", str(out),
            "--num-pairs", str(num_pairs), "--num-keypoints", "64", "--min-texture", "10", "--val-fraction", "0.25"]


def _kill_while_writing(cmd, folder: Path, sig) -> subprocess.CompletedProcess:
    """Start `cmd`, send `sig` once its temporary output file exists, return the finished process."""
    # A harness may run the tests with SIGTERM blocked, and children inherit the mask: unblock it in the child
    # so the signal reaches the handler under test (otherwise it stays pending and prepare runs to the end).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            preexec_fn=lambda: signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGTERM]))
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        tmp = list(folder.glob(".train.h5.tmp-*"))
        if tmp and tmp[0].stat().st_size > 0:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "prepare finished before it could be interrupted: " + proc.stderr.read()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def test_interrupted_prepare_leaves_nothing_and_rerun_completes(photo_dir, tmp_path):
    out, val = tmp_path / "train.h5", tmp_path / "train_val.h5"
    n = 40
    cmd = _prepare_cmd(photo_dir, out, n)
    # SIGTERM (e.g. a scheduler stopping the job): one line, exit 143, no output, no temporary file
    term = _kill_while_writing(cmd, tmp_path, signal.SIGTERM)
    assert term.returncode == 143 and "Traceback" not in term.stderr, term.stderr
    assert term.stderr.strip().splitlines() == ["terminated"]
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    # SIGKILL: nothing can run, so a temporary file stays, but no output file appears
    kill = _kill_while_writing(cmd, tmp_path, signal.SIGKILL)
    assert kill.returncode == -signal.SIGKILL
    assert not out.exists() and not val.exists()
    stale = list(tmp_path.glob(".train.h5.tmp-*"))
    assert stale
    # the rerun removes the leftover and writes every pair exactly once
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.h5", "train_val.h5"]
    with h5py.File(out) as f, h5py.File(val) as g:
        keys_train, keys_val = sorted(f["pairs"]), sorted(g["pairs"])
    assert len(keys_train) + len(keys_val) == n
    assert keys_train == [f"{i:07d}" for i in range(len(keys_train))]
