"""`samcli match-pairs` and sam.match_pairs: hloc layout, original pixels, resume, batching, bad input, crash safety,
and a COLMAP import of the files with pycolmap."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from sam import SAM
from eval_fixtures import tiny_weights as shared_tiny_weights
from sam.match_pairs import match_batch, match_pairs
from sam.io import hloc
from sam.io.weights import save_weights
from samcli.main import app

ASSETS = Path(__file__).resolve().parents[1] / "assets"
K = 256
PAIRS = [("graf1.png", "sub/graf3.png"), ("graf1.png", "warp.png"), ("sub/graf3.png", "graf1.png"),
         ("graf1.png", "big/graf1_x2.png"), ("sparse.png", "graf1.png"), ("warp.png", "sparse.png")]


def tiny_weights(path: Path, seed: int = 0, noise: float = 0.02) -> Path:
    """eval_fixtures.tiny_weights at nearest-neighbour matching (so it finds matches), every weight perturbed."""
    return shared_tiny_weights(path, seed, noise, nn_init=True, alpha_init=1000)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Images (one in a subfolder, one 2x upscaled, one mostly flat so it has fewer keypoints), weights, pairs."""
    root = tmp_path_factory.mktemp("scene")
    images = root / "images"
    (images / "sub").mkdir(parents=True)
    (images / "big").mkdir()
    g1 = cv2.imread(str(ASSETS / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(images / "graf1.png"), g1)
    cv2.imwrite(str(images / "sub" / "graf3.png"), cv2.imread(str(ASSETS / "graf3.png"), cv2.IMREAD_GRAYSCALE))
    h, w = g1.shape
    H = np.array([[0.9, 0.1, 30], [-0.05, 0.95, 20], [1e-4, 0, 1]])
    cv2.imwrite(str(images / "warp.png"), cv2.warpPerspective(g1, H, (w, h)))
    cv2.imwrite(str(images / "big" / "graf1_x2.png"), cv2.resize(g1, (2 * w, 2 * h), interpolation=cv2.INTER_NEAREST))
    sparse = np.full_like(g1, 128)
    sparse[200:300, 300:400] = g1[200:300, 300:400]
    cv2.imwrite(str(images / "sparse.png"), sparse)
    (root / "pairs.txt").write_text("# hloc pairs\n" + "\n".join(f"{a} {b} 0.5" for a, b in PAIRS) + "\n\n")
    return {"root": root, "images": images, "pairs": root / "pairs.txt", "weights": tiny_weights(root / "w.safetensors")}


def cli(scene, out: Path, *extra, pairs=None):
    args = ["match-pairs", str(pairs or scene["pairs"]), "--image-dir", str(scene["images"]), "--features",
            str(out / "features.h5"), "--matches", str(out / "matches.h5"), "--weights", str(scene["weights"]),
            "--max-keypoints", str(K), "--resize", "800", "--device", "cpu", "--dtype", "float32", *extra]
    return CliRunner().invoke(app, args)


def read_all(path: Path) -> dict:
    """{dataset path: array} of a whole h5 file."""
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


@pytest.fixture(scope="module")
def first_run(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = cli(scene, out, "--batch-size", "3")
    assert result.exit_code == 0, result.output
    return out, result


def test_hloc_layout(scene, first_run):
    out, result = first_run
    assert "6 pairs: 5 matched, 1 from their reverse, 0 already" in result.stdout
    names = sorted({n for p in PAIRS for n in p})
    with h5py.File(out / "features.h5", "r") as f:
        assert isinstance(f["sub"], h5py.Group) and isinstance(f["sub/graf3.png"], h5py.Group)  # nested as hloc
        counts = {}
        for n in names:
            g = f[n]
            img = cv2.imread(str(scene["images"] / n), cv2.IMREAD_GRAYSCALE)
            kp, desc, sc, size = g["keypoints"][()], g["descriptors"][()], g["scores"][()], g["image_size"][()]
            N = len(kp)
            counts[n] = N
            assert kp.dtype == np.float32 and kp.shape == (N, 2) and 0 < N <= K
            assert desc.shape == (128, N), "descriptors are stored (D, N)"
            np.testing.assert_allclose(np.linalg.norm(desc, axis=0), 1, atol=1e-4)
            assert sc.shape == (N,)
            assert tuple(size) == (img.shape[1], img.shape[0])  # (W, H) of the original image
            assert kp[:, 0].min() >= 0 and kp[:, 0].max() < size[0] and kp[:, 1].min() >= 0 and kp[:, 1].max() < size[1]
    assert counts["sparse.png"] < counts["graf1.png"], "the sparse image should have fewer keypoints (padding is exercised)"
    with h5py.File(out / "matches.h5", "r") as f:
        for n0, n1 in PAIRS:
            key = n0.replace("/", "-") + "/" + n1.replace("/", "-")
            assert key == hloc.pair_name(n0, n1)
            m0, s0 = f[key]["matches0"][()], f[key]["matching_scores0"][()]
            assert m0.shape == (counts[n0],) and s0.shape == (counts[n0],)
            assert np.issubdtype(m0.dtype, np.integer) and m0.min() >= -1 and m0.max() < counts[n1]
            valid = m0 >= 0
            assert valid.sum() > 0 and len(np.unique(m0[valid])) == valid.sum()  # one-to-one
            assert np.all(s0[~valid] == 0) and np.all(s0[valid] > 0)
        # the reverse pair is the exact inverse of the forward one
        fwd = f["graf1.png/sub-graf3.png/matches0"][()]
        rev = f["sub-graf3.png/graf1.png/matches0"][()]
        for i in np.nonzero(fwd >= 0)[0]:
            assert rev[fwd[i]] == i
        assert (rev >= 0).sum() == (fwd >= 0).sum()


def test_keypoints_in_original_pixels(first_run):
    """The 2x copy is extracted at 800 px (--resize), i.e. on the same pixels as graf1: its stored keypoints
    must be graf1's times two, and matching the two gives the identity (same normalised input)."""
    out, _ = first_run
    with h5py.File(out / "features.h5", "r") as f:
        kp1, kp2 = f["graf1.png/keypoints"][()], f["big/graf1_x2.png/keypoints"][()]
        assert tuple(f["big/graf1_x2.png/image_size"][()]) == (1600, 1280)
        np.testing.assert_allclose(kp2, 2 * kp1, atol=1.0)
        assert kp2.max() > 900  # really in the big image's pixels
        d1, d2 = f["graf1.png/descriptors"][()], f["big/graf1_x2.png/descriptors"][()]
    with h5py.File(out / "matches.h5", "r") as f:
        m0 = f["graf1.png/big-graf1_x2.png/matches0"][()]
    np.testing.assert_allclose(d2, d1, atol=1e-3)  # the same pixels were described
    valid = m0 >= 0
    assert valid.mean() > 0.5 and (m0[valid] == np.nonzero(valid)[0]).mean() > 0.9


def test_match_command_gives_the_match_pairs_result(scene, first_run, tmp_path):
    """`samcli match` on one pair gives the keypoints and matches that `match-pairs` stored for it (the same gray
    decoding, resizing and model): a user's single-pair check predicts the batch job."""
    out, _ = first_run
    r = CliRunner().invoke(app, ["match", str(scene["images"] / "graf1.png"), str(scene["images"] / "sub/graf3.png"),
                                 "--weights", str(scene["weights"]), "--max-keypoints", str(K), "--resize", "800",
                                 "--dtype", "float32", "--ransac", "none", "--save", str(tmp_path / "m.npz")])
    assert r.exit_code == 0, r.output
    m = np.load(tmp_path / "m.npz")
    with h5py.File(out / "features.h5", "r") as f, h5py.File(out / "matches.h5", "r") as g:
        np.testing.assert_array_equal(m["keypoints0"], f["graf1.png/keypoints"][()])
        np.testing.assert_array_equal(m["keypoints1"], f["sub/graf3.png/keypoints"][()])
        m0 = g["graf1.png/sub-graf3.png/matches0"][()]
    stored = np.stack([np.nonzero(m0 >= 0)[0], m0[m0 >= 0]], 1)
    np.testing.assert_array_equal(m["matches"], stored)


def test_rerun_skips_and_resumes(scene, first_run, tmp_path):
    out, _ = first_run
    import shutil

    shutil.copytree(out, tmp_path / "o")
    o = tmp_path / "o"
    before = read_all(o / "matches.h5")
    result = cli(scene, o)
    assert result.exit_code == 0, result.output
    assert "0 matched, 0 from their reverse, 6 already" in result.stdout and "0 extracted, 5 reused" in result.stdout
    after = read_all(o / "matches.h5")
    assert before.keys() == after.keys() and all(np.array_equal(before[k], after[k]) for k in before)

    # a pair lost from matches.h5 (e.g. an interrupted run) is the only one recomputed
    with h5py.File(o / "matches.h5", "a") as f:
        del f["graf1.png/warp.png"]
        del f["sparse.png/graf1.png/matching_scores0"]  # an incomplete group is redone too
    result = cli(scene, o)
    assert "2 matched, 0 from their reverse, 4 already" in result.stdout and "0 extracted" in result.stdout
    again = read_all(o / "matches.h5")
    assert all(np.allclose(before[k], again[k], atol=1e-6) for k in before)

    # incomplete features: that image is extracted again and all its pairs are redone
    with h5py.File(o / "features.h5", "a") as f:
        del f["warp.png/scores"]
    result = cli(scene, o)
    assert "2 matched, 0 from their reverse, 4 already" in result.stdout and "1 extracted, 4 reused" in result.stdout
    with h5py.File(o / "features.h5", "r") as f:
        assert hloc.feature_group_status(f, "warp.png")[0]

    # a new pair in the pairs file: only it is matched
    pairs = tmp_path / "more.txt"
    pairs.write_text(scene["pairs"].read_text() + "big/graf1_x2.png sub/graf3.png\n")
    result = cli(scene, o, pairs=pairs)
    assert "7 pairs: 1 matched, 0 from their reverse, 6 already" in result.stdout and "0 extracted" in result.stdout


def test_batched_equals_one_by_one(scene, tmp_path):
    kw = dict(weights=scene["weights"], max_keypoints=K, resize=800, dtype="float32")  # exact equality: fp32 reference
    r1 = match_pairs(scene["pairs"], scene["images"], tmp_path / "f1.h5", tmp_path / "m1.h5", batch_size=1, **kw)
    r4 = match_pairs(scene["pairs"], scene["images"], tmp_path / "f4.h5", tmp_path / "m4.h5", batch_size=4, **kw)
    assert r1.matched == r4.matched == 5
    a, b = read_all(tmp_path / "m1.h5"), read_all(tmp_path / "m4.h5")
    assert a.keys() == b.keys() and len(a) == 2 * len(PAIRS)
    for k in a:
        if k.endswith("matches0"):
            assert np.array_equal(a[k], b[k]), k
        else:
            np.testing.assert_allclose(a[k], b[k], atol=1e-4)


def test_match_batch_pads_with_masks(scene):
    """The padded batch call gives what one call per pair gives, with unequal keypoint counts."""
    from sam.matching import Matcher

    matcher = Matcher(scene["weights"], max_keypoints=K, dtype="float32")
    img = cv2.imread(str(scene["images"] / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    f0 = matcher.extract(img)
    f1 = matcher.extract(cv2.imread(str(scene["images"] / "sub" / "graf3.png"), cv2.IMREAD_GRAYSCALE))
    sparse = np.full_like(img, 128)
    sparse[200:300, 300:400] = img[200:300, 300:400]
    f2 = matcher.extract(sparse)
    empty = matcher.extract(np.full((64, 64), 128, np.uint8))
    assert len(f2) < len(f0) and len(empty) == 0
    pairs = [(f0, f1), (f2, f0), (f1, f2), (empty, f0), (f2, f2)]
    batched = match_batch(matcher.model, pairs)
    for (m, s), (f, g) in zip(batched, pairs):
        m1, s1 = match_batch(matcher.model, [(f, g)])[0]
        assert m.shape == (len(f),) and np.array_equal(m, m1)
        np.testing.assert_allclose(s, s1, atol=1e-5)
        if len(f) and len(g):  # and the same as the Matcher's own single-pair path
            single = matcher.match_features(f, g)
            assert np.array_equal(m, single["matches0"])
    assert np.all(batched[3][0] == -1)
    assert (batched[0][0] >= 0).sum() > 10


# ---------------------------------------------------------------- bad input
def test_bad_pairs_files(scene, tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n\n")
    r = cli(scene, tmp_path, pairs=empty)
    assert r.exit_code == 1 and "no pairs" in r.stderr and "Traceback" not in r.output
    one = tmp_path / "one.txt"
    one.write_text("graf1.png\n")
    r = cli(scene, tmp_path, pairs=one)
    assert r.exit_code == 1 and "line 1" in r.stderr
    missing = tmp_path / "missing.txt"
    missing.write_text("graf1.png nope1.png\nnope2.png sub/nope3.png\ngraf1.png warp.png\n")
    r = cli(scene, tmp_path, pairs=missing)
    assert r.exit_code == 1 and "3 image(s)" in r.stderr
    assert "nope1.png" in r.stderr and "nope2.png" in r.stderr and "sub/nope3.png" in r.stderr
    r = cli(scene, tmp_path, pairs=tmp_path / "absent.txt")
    assert r.exit_code == 1 and "pairs file not found" in r.stderr
    bad = tmp_path / "bad.txt"
    bad.write_text("../graf1.png warp.png\n")
    r = cli(scene, tmp_path, pairs=bad)
    assert r.exit_code == 1 and "bad image name" in r.stderr
    assert not (tmp_path / "features.h5").exists() and not (tmp_path / "matches.h5").exists()


def test_parse_pairs():
    text = "# c\n\na.png sub/b.png 0.3 extra\r\nsub/b.png a.png  # reversed\na.png sub/b.png\n c/d.jpg c/d.jpg\n"
    assert hloc.parse_pairs(text) == [("a.png", "sub/b.png"), ("sub/b.png", "a.png"), ("c/d.jpg", "c/d.jpg")]
    assert hloc.pair_name("sub/b.png", "x/y/z.png") == "sub-b.png/x-y-z.png"
    with pytest.raises(ValueError, match="same matches.h5 key"):
        hloc.parse_pairs("a/b.png c.png\na-b.png c.png\n")
    for bad in ("/abs.png b.png", "a//b.png c.png", "./a.png b.png", "a\\b.png c.png"):
        with pytest.raises(ValueError, match="bad image name"):
            hloc.parse_pairs(bad)


def test_unreadable_image_keeps_finished_work(scene, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    (images / "a.png").write_bytes((scene["images"] / "graf1.png").read_bytes())
    (images / "b.png").write_bytes(b"not a png")
    pairs = tmp_path / "p.txt"
    pairs.write_text("a.png b.png\n")
    r = CliRunner().invoke(app, ["match-pairs", str(pairs), "--image-dir", str(images), "--features", str(tmp_path / "f.h5"),
                                 "--matches", str(tmp_path / "m.h5"), "--weights", str(scene["weights"]),
                                 "--max-keypoints", str(K)])
    assert r.exit_code == 1 and "not a readable image" in r.stderr and "b.png" in r.stderr
    with h5py.File(tmp_path / "f.h5", "r") as f:  # a.png's features were committed: a rerun starts from them
        assert hloc.feature_group_status(f, "a.png")[0] and "b.png" not in f


def test_missing_weights_write_nothing(scene, tmp_path):
    r = CliRunner().invoke(app, ["match-pairs", str(scene["pairs"]), "--image-dir", str(scene["images"]),
                                 "--features", str(tmp_path / "f.h5"), "--matches", str(tmp_path / "m.h5"),
                                 "--weights", str(tmp_path / "none.safetensors")])
    assert r.exit_code == 1 and "weights not found" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_truncated_and_foreign_features(scene, first_run, tmp_path):
    out, _ = first_run
    data = (out / "features.h5").read_bytes()
    (tmp_path / "features.h5").write_bytes(data[: len(data) // 3])
    r = cli(scene, tmp_path)
    assert r.exit_code == 1 and "not a readable HDF5 file" in r.stderr and "Traceback" not in r.output
    assert (tmp_path / "features.h5").read_bytes() == data[: len(data) // 3] and not (tmp_path / "matches.h5").exists()

    # hloc-written features of another descriptor size: a clear error, nothing changed
    (tmp_path / "features.h5").unlink()
    with h5py.File(tmp_path / "features.h5", "w") as f:
        g = f.create_group("graf1.png")
        g["keypoints"] = np.zeros((5, 2), np.float16)
        g["descriptors"] = np.zeros((64, 5), np.float16)
        g["scores"] = np.ones(5, np.float16)
        g["image_size"] = np.array([800, 640])
    r = cli(scene, tmp_path)
    assert r.exit_code == 1 and "64-d descriptors" in r.stderr and "takes 128-d" in r.stderr

    # hloc-written features (float16, no attributes) of the right size are reused as they are
    src = read_all(out / "features.h5")
    (tmp_path / "features.h5").unlink()
    with h5py.File(tmp_path / "features.h5", "w") as f:
        for k, v in src.items():
            f[k] = v.astype(np.float16) if v.dtype == np.float32 else v
    r = cli(scene, tmp_path)
    assert r.exit_code == 0, r.output
    assert "0 extracted, 5 reused" in r.stdout

    # features made with other settings are not mixed in silently
    r = CliRunner().invoke(app, ["match-pairs", str(scene["pairs"]), "--image-dir", str(scene["images"]),
                                 "--features", str(out / "features.h5"), "--matches", str(tmp_path / "m2.h5"),
                                 "--weights", str(scene["weights"]), "--max-keypoints", "100", "--resize", "800"])
    assert r.exit_code == 1 and "max_keypoints=256" in r.stderr and not (tmp_path / "m2.h5").exists()


KILL_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import sam.io.hloc as hloc
    from sam.match_pairs import match_pairs

    pairs, images, out, weights, which = sys.argv[1:6]
    target = Path(out) / which
    original = hloc.write_group

    def write_group(f, name, datasets):
        # die half-way through a group, during a commit that extends an existing file
        if Path(f.filename).name.startswith("." + which) and target.exists():
            g = f.create_group(name)
            g.create_dataset("keypoints" if "keypoints" in datasets else "matches0", data=next(iter(datasets.values())))
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        original(f, name, datasets)

    hloc.write_group = write_group
    match_pairs(pairs, images, Path(out) / "features.h5", Path(out) / "matches.h5", weights=weights,
                max_keypoints=256, resize=800, batch_size=1, commit_interval=0.0)
""")


@pytest.mark.parametrize("which", ["matches.h5", "features.h5"])
def test_kill_9_mid_write_leaves_valid_files(scene, tmp_path, which):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(scene["pairs"]), str(scene["images"]), str(tmp_path),
                           str(scene["weights"]), which], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr
    assert list(tmp_path.glob(f".{which}.tmp-*")), "the kill should have hit a commit in progress"
    with h5py.File(tmp_path / which, "r") as f:  # the committed file is intact and holds only complete groups
        if which == "features.h5":
            names = sorted({n for p in PAIRS for n in p})
            present = [n for n in names if n in f]
            assert 0 < len(present) < len(names) and all(hloc.feature_group_status(f, n)[0] for n in present)
            done_pairs = 0
        else:
            keys = [hloc.pair_name(*p) for p in PAIRS if hloc.pair_name(*p) in f]
            assert 0 < len(keys) < len(PAIRS)
            assert all(set(f[k]) == {"matches0", "matching_scores0"} for k in keys)
            done_pairs = len(keys)
    r = cli(scene, tmp_path, "--batch-size", "2")
    assert r.exit_code == 0, r.output
    assert f"{done_pairs} already" in r.stdout
    assert not list(tmp_path.glob(".*.tmp-*")), "stale temporaries are removed"
    with h5py.File(tmp_path / "matches.h5", "r") as f:
        assert all(hloc.pair_name(*p) in f for p in PAIRS)


# ---------------------------------------------------------------- COLMAP
def test_pycolmap_database_import(scene, first_run, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    out, _ = first_run
    names = sorted({n for p in PAIRS for n in p})
    db = pycolmap.Database.open(str(tmp_path / "database.db"))
    ids, counts = {}, {}
    with h5py.File(out / "features.h5", "r") as f:
        for n in names:
            w, h = (int(v) for v in f[n]["image_size"][()])
            cam = pycolmap.Camera.create_from_model_name(0, "SIMPLE_RADIAL", 1.2 * max(w, h), w, h)
            cam_id = db.write_camera(cam)
            ids[n] = db.write_image(pycolmap.Image(name=n, camera_id=cam_id))
            kp = f[n]["keypoints"][()].astype(np.float32) + 0.5  # COLMAP's pixel origin is the corner (as hloc)
            db.write_keypoints(ids[n], kp)
            counts[n] = len(kp)
    expected = {}
    with h5py.File(out / "matches.h5", "r") as f:
        for n0, n1 in PAIRS:
            if (n1, n0) in expected:  # COLMAP stores one match list per unordered pair
                continue
            m0 = f[hloc.pair_name(n0, n1)]["matches0"][()]
            idx = np.nonzero(m0 >= 0)[0]
            pairs = np.stack([idx, m0[idx]], 1).astype(np.uint32)
            db.write_matches(ids[n0], ids[n1], pairs)
            expected[(n0, n1)] = pairs
    assert db.num_images() == len(names) and db.num_cameras() == len(names)
    assert db.num_keypoints() == sum(counts.values())
    for n in names:
        assert db.num_keypoints_for_image(ids[n]) == counts[n]
    assert db.num_matched_image_pairs() == len(expected)
    for (n0, n1), pairs in expected.items():
        np.testing.assert_array_equal(db.read_matches(ids[n0], ids[n1]), pairs)
    db.close()


def test_superpoint_features(scene, tmp_path):
    from sam.features.superpoint import SuperPointNet

    torch.manual_seed(0)
    torch.save(SuperPointNet().state_dict(), tmp_path / "superpoint_v1.pth")
    m = SAM(input_dim=256, descriptor_dim=32, n_layers=1, num_heads=2, sinkhorn_iterations=10)
    save_weights(m, tmp_path / "sp.safetensors", {"features": "superpoint"})
    pairs = tmp_path / "p.txt"
    pairs.write_text("graf1.png sub/graf3.png\n")
    args = ["match-pairs", str(pairs), "--image-dir", str(scene["images"]), "--features", str(tmp_path / "f.h5"),
            "--matches", str(tmp_path / "m.h5"), "--weights", str(tmp_path / "sp.safetensors"), "--max-keypoints", "128"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1 and "--superpoint-weights" in r.stderr
    r = CliRunner().invoke(app, args + ["--superpoint-weights", str(tmp_path / "superpoint_v1.pth")])
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "f.h5", "r") as f:
        assert f.attrs["sam_extractor"] == "superpoint"
        assert f["sub/graf3.png/descriptors"].shape == (256, 128) and f["sub/graf3.png/keypoints"].shape == (128, 2)
    with h5py.File(tmp_path / "m.h5", "r") as f:
        assert f["graf1.png/sub-graf3.png/matches0"].shape == (128,)
