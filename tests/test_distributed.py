"""sam.distributed: match-pairs on a local Ray cluster of 2 workers writes the same features.h5 / matches.h5 as the
one-process run (bit for bit at the same thread count), resumes from the same commits, survives a worker killed
mid-job (Ray retries its task), reports an unreadable image in the same line; without Ray, --ray says how to
install it."""
import sys

import cv2
import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from conftest import textured_photo
from eval_fixtures import tiny_weights
from sam.io import hloc
from sam.match_pairs import match_pairs
from samcli.main import app

K = 128
PAIRS = [("a.png", "b.png"), ("a.png", "sub/c.png"), ("b.png", "sub/c.png"), ("sub/c.png", "a.png"),
         ("d.png", "a.png"), ("b.png", "d.png"), ("sub/c.png", "d.png")]


def read_all(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def assert_same_files(a, b):
    for name in ("features.h5", "matches.h5"):
        x, y = read_all(a / name), read_all(b / name)
        assert x.keys() == y.keys(), name
        for k in x:
            assert x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]), (name, k)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray_scene")
    images = root / "images"
    (images / "sub").mkdir(parents=True)
    base = textured_photo(3, size=(360, 280))
    for k, name in enumerate(["a.png", "b.png", "sub/c.png", "d.png"]):
        M = cv2.getRotationMatrix2D((180, 140), 4.0 * k, 1.0 + 0.05 * k)
        cv2.imwrite(str(images / name), cv2.warpAffine(base, M, (360, 280), borderMode=cv2.BORDER_REFLECT))
    pairs = root / "pairs.txt"
    pairs.write_text("".join(f"{a} {b}\n" for a, b in PAIRS))
    weights = tiny_weights(root / "w.safetensors", 0, 0.02, nn_init=True, alpha_init=1000)
    return {"root": root, "images": images, "pairs": pairs, "weights": weights}


def run(scene, out, **kw):
    return match_pairs(scene["pairs"], scene["images"], out / "features.h5", out / "matches.h5", weights=scene["weights"],
                       max_keypoints=K, resize=320, dtype="float32", commit_interval=0.0, **kw)


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory):
    """The one-process run at 1 torch thread (the Ray tasks' thread count)."""
    out = tmp_path_factory.mktemp("one")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        report = run(scene, out)
    finally:
        torch.set_num_threads(threads)
    assert report.matched == 6 and report.inverted == 1
    return out, report


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")  # CI installs it (the test extra); skipped only where Ray is not installed
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_two_workers_equal_one_process(scene, reference, cluster, tmp_path):
    ref, ref_report = reference
    report = run(scene, tmp_path, ray="local", ray_workers=2)
    assert (report.matched, report.inverted, report.extracted) == (ref_report.matched, ref_report.inverted, 4)
    assert_same_files(ref, tmp_path)
    assert hloc.root_attrs(tmp_path / "matches.h5") == hloc.root_attrs(ref / "matches.h5")
    assert cluster.is_initialized(), "a cluster the caller started is left running"


@pytest.mark.parametrize("stage", ["features", "matching"])
def test_killed_worker_is_retried(scene, reference, cluster, tmp_path, monkeypatch, stage):
    marker = tmp_path / "killed"
    monkeypatch.setenv("SAM_RAY_KILL_WORKER", f"{stage}:{marker}")
    out = tmp_path / "out"
    out.mkdir()
    report = run(scene, out, ray="local", ray_workers=2)
    assert marker.is_file(), "the fault injection should have killed a worker"
    assert report.matched == 6 and report.extracted == 4
    assert_same_files(reference[0], out)


def test_resumes_from_committed_matches(scene, reference, cluster, tmp_path):
    import shutil

    for name in ("features.h5", "matches.h5"):
        shutil.copy(reference[0] / name, tmp_path / name)
    with h5py.File(tmp_path / "matches.h5", "a") as f:  # an interrupted run: two pairs never committed
        del f["a.png/b.png"]
        del f["b.png/d.png"]
    with h5py.File(tmp_path / "features.h5", "a") as f:  # and one image's features incomplete
        del f["d.png/scores"]
    report = run(scene, tmp_path, ray="local", ray_workers=2)
    assert report.extracted == 1 and report.reused_features == 3
    # d.png's three pairs are redone with its new features, and a.png/b.png
    assert report.matched == 4 and report.skipped == 3
    assert_same_files(reference[0], tmp_path)


def test_unreadable_image_same_error(scene, cluster, tmp_path):
    import shutil

    images = tmp_path / "images"
    shutil.copytree(scene["images"], images)
    (images / "sub" / "c.png").write_bytes(b"not a png")
    errors = []
    for sub, kw in (("one", {}), ("ray", {"ray": "local", "ray_workers": 2})):
        out = tmp_path / sub
        out.mkdir()
        with pytest.raises(ValueError) as e:
            match_pairs(scene["pairs"], images, out / "f.h5", out / "m.h5", weights=scene["weights"], max_keypoints=K,
                        resize=320, commit_interval=0.0, **kw)
        errors.append(str(e.value))
        with h5py.File(out / "f.h5", "r") as f:  # the images before it were committed
            assert hloc.feature_group_status(f, "a.png")[0] and "sub/c.png" not in f
    assert errors[0] == errors[1] and "not a readable image" in errors[0] and str(images / "sub" / "c.png") in errors[0]


def test_cli_ray(scene, cluster, tmp_path):
    r = CliRunner().invoke(app, ["match-pairs", str(scene["pairs"]), "--image-dir", str(scene["images"]),
                                 "--features", str(tmp_path / "f.h5"), "--matches", str(tmp_path / "m.h5"),
                                 "--weights", str(scene["weights"]), "--max-keypoints", str(K), "--resize", "320",
                                 "--device", "cpu", "--dtype", "float32", "--ray", "local", "--ray-workers", "2"])
    assert r.exit_code == 0, r.output
    assert "7 pairs: 6 matched, 1 from their reverse, 0 already" in r.stdout


def test_reconstruct_on_ray_with_a_peer(cluster, tmp_path):
    """`samcli reconstruct --ray` with the ratio test on RootSIFT (a peer matcher on the workers): a model, and the
    same features and matches as the one-process run."""
    from sam.data.synthetic_scene import make_scene

    make_scene(tmp_path / "scene", views=5, size=(400, 300), textures="procedural", seed=1)
    images = tmp_path / "scene" / "synthetic" / "dense0" / "imgs"
    args = ["--matcher", "nn-ratio", "--features", "rootsift", "--max-keypoints", "512", "--camera-mode", "single",
            "--device", "cpu"]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        r = CliRunner().invoke(app, ["reconstruct", str(images), str(tmp_path / "one"), *args])
    finally:
        torch.set_num_threads(threads)
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["reconstruct", str(images), str(tmp_path / "ray"), *args, "--ray", "local",
                                 "--ray-workers", "2"])
    assert r.exit_code == 0, r.output
    assert "on Ray (local)" in r.stderr and "images registered" in r.stdout
    assert_same_files(tmp_path / "one", tmp_path / "ray")
    assert (tmp_path / "ray" / "sparse" / "0" / "images.bin").is_file()


def test_without_ray_one_line(scene, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as where it is not installed
    for command in (["match-pairs", str(scene["pairs"]), "--image-dir", str(scene["images"]), "--features",
                     str(tmp_path / "f.h5"), "--matches", str(tmp_path / "m.h5"), "--ray", "local"],
                    ["reconstruct", str(scene["images"]), str(tmp_path / "out"), "--ray", "auto"]):
        r = CliRunner().invoke(app, command)
        assert r.exit_code == 1 and "needs Ray, which is not installed: pip install ray" in r.stderr, r.output
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert list(tmp_path.iterdir()) == []


def test_shard_sizes():
    from sam.distributed import parse_fault, shard_size, shards

    assert shard_size(100, 2, 32, 8) == 16 and shard_size(3, 2, 32, 4) == 4 and shard_size(1000, 2, 32, 1) == 32
    assert [len(s) for s in shards(list(range(10)), 4)] == [4, 4, 2]
    assert parse_fault("matching:/tmp/x") == ("matching", "/tmp/x") and parse_fault("") is None
    with pytest.raises(ValueError, match="STAGE:MARKER"):
        parse_fault("train:/tmp/x")
