"""MegaDepth: COLMAP reading, overlap, pair sampling, the index, depth ground truth and the dataset."""
import shutil

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from sam.data import build_dataset, colmap
from sam.data.depth import depth_ground_truth, pixel_K, project, read_depth
from sam.data.megadepth import (MegaDepthDataset, SceneInfo, cache_features, load_scene_info, overlap_matrix,
                                pair_scale_ratio, prepare_megadepth, read_index, sample_pairs)
from sam.data.pairs import collate, to_model_input
from sam.data.synthetic_scene import make_scene
from samcli.main import app

SIZE = (320, 240)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("md")
    make_scene(out, views=5, seed=0, size=SIZE)
    index = out / "index.npz"
    prepare_megadepth(out, index, pairs_per_scene=20, overlap_range=(0.1, 0.9))
    return out, index


# ---------------------------------------------------------------- COLMAP and overlap
def test_overlap_matrix_on_known_sets():
    ov = overlap_matrix([[1, 2, 3, 4], [3, 4, 5], [1, 2, 3, 4], [9], []])
    assert ov[0, 2] == 1.0 and ov[2, 0] == 1.0        # identical views
    assert ov[0, 3] == 0.0 and ov[3, 0] == 0.0        # disjoint views
    assert ov[0, 1] == pytest.approx(0.5) and ov[1, 0] == pytest.approx(2 / 3)
    assert (ov[4] == 0).all() and (ov[:, 4] == 0).all()


def test_scale_ratio():
    ids = np.arange(5)
    assert pair_scale_ratio((ids, np.full(5, 2.0)), (ids, np.full(5, 1.0))) == pytest.approx(2.0)
    assert pair_scale_ratio((ids, np.full(5, 1.0)), (ids, np.full(5, 2.0))) == pytest.approx(2.0)
    assert np.isnan(pair_scale_ratio((ids, np.ones(5)), (ids + 10, np.ones(5))))


# A COLMAP text model of COLMAP's legacy layout (no rigs / frames files), written by hand: image 1 has a rotation
# and a point, image 2 no 2D points, camera 2 a distorted model.
Q = "0.923380516876639 0.102597835208515 -0.205195670417031 0.307793505625546"  # a unit quaternion (w x y z): (0.9, 0.1, -0.2, 0.3) normalised
LEGACY_MODEL = {
    "cameras.txt": "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 PINHOLE 64 48 50 51 32 24\n"
                   "2 SIMPLE_RADIAL 64 48 40 31 23 0.01\n",
    "images.txt": f"1 {Q} 0.1 0.2 0.3 1 a.jpg\n1 2 7 3 4 -1\n2 1 0 0 0 0 0 0 2 sub/b.jpg\n\n"
                  "3 1 0 0 0 1 1 1 1 c.jpg\n5 6 7\n",
    "points3D.txt": "7 1 2 3 128 128 128 0.5 1 0 3 0\n",
}


def _quaternion_matrix(w, x, y, z):
    w, x, y, z = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_colmap_text_and_binary_models_read_the_same(tmp_path):
    import pycolmap

    (tmp_path / "txt").mkdir(), (tmp_path / "bin").mkdir()
    for name, text in LEGACY_MODEL.items():
        (tmp_path / "txt" / name).write_text(text)
    pycolmap.Reconstruction(str(tmp_path / "txt")).write_binary(str(tmp_path / "bin"))
    for folder in ("txt", "bin"):
        views, points = colmap.read_model(tmp_path / folder)
        assert [v.name for v in views] == ["a.jpg", "c.jpg", "sub/b.jpg"]
        a, c, b = views
        np.testing.assert_allclose(a.pose[:3, :3], _quaternion_matrix(*map(float, Q.split())), atol=1e-9)
        np.testing.assert_allclose(a.pose[:3, 3], [0.1, 0.2, 0.3])
        np.testing.assert_allclose(c.pose[:3, 3], 1.0)
        assert a.K[1, 1] == 51.0 and b.K[0, 0] == b.K[1, 1] == 40.0 and b.K[0, 2] == 31.0 and a.size == (64, 48)
        assert a.point3D_ids.tolist() == [7] and c.point3D_ids.tolist() == [7] and len(b.point3D_ids) == 0
        np.testing.assert_allclose(points[7], [1, 2, 3])


def test_missing_or_malformed_model_is_a_clear_error(tmp_path):
    with pytest.raises(colmap.ColmapError, match="no COLMAP model"):
        colmap.read_model(tmp_path)
    for n in ("cameras", "images", "points3D"):
        (tmp_path / f"{n}.bin").write_bytes(b"\x05\x00")
    with pytest.raises(colmap.ColmapError, match="malformed COLMAP model"):
        colmap.read_model(tmp_path)


# ---------------------------------------------------------------- pair sampling and the index
def test_sample_pairs_respects_range_and_bins():
    rng = np.random.default_rng(0)
    n = 40
    ov = rng.uniform(0, 1, (n, n))
    info = SceneInfo("s", [f"{i}" for i in range(n)], [""] * n, np.zeros((n, 3, 3)), np.zeros((n, 4, 4)), ov)
    pairs = sample_pairs(info, 90, (0.1, 0.7), bins=3, rng=rng)
    assert len(pairs) == 90 and len({(i, j) for i, j, *_ in pairs}) == 90
    sym = np.minimum(ov, ov.T)
    for i, j, o, _ in pairs:
        assert i < j and o == sym[i, j] and 0.1 < o <= 0.7
    counts = np.histogram([o for _, _, o, _ in pairs], bins=np.linspace(0.1, 0.7, 4))[0]
    assert (counts == 30).all()
    # a bin short of candidates hands its share to the others
    ov2 = np.full((n, n), 0.65)
    ov2[:3, :3] = 0.15
    info2 = SceneInfo("s", info.image_paths, info.depth_paths, info.intrinsics, info.poses, ov2)
    pairs2 = sample_pairs(info2, 30, (0.1, 0.7), bins=3, rng=rng)
    assert len(pairs2) == 30 and sum(o < 0.3 for _, _, o, _ in pairs2) == 3
    # scale filter
    sr = np.where(np.arange(n)[:, None] % 2 == 0, 3.0, np.full((n, n), 1.2))
    info3 = SceneInfo("s", info.image_paths, info.depth_paths, info.intrinsics, info.poses, ov, scale_ratio=sr)
    assert all(s <= 2.0 for *_, s in sample_pairs(info3, 50, (0.1, 0.7), rng=rng, max_scale_ratio=2.0))


def test_colmap_and_scene_info_paths_give_the_same_index(scene, tmp_path):
    out, index = scene
    a = read_index(index)
    prepare_megadepth(out, tmp_path / "si.npz", scene_info_dir=out / "scene_info", pairs_per_scene=20,
                      overlap_range=(0.1, 0.9))
    b = read_index(tmp_path / "si.npz")
    assert len(a["pairs"]) > 3 and a["config"]["overlap"] == [0.1, 0.9]
    pa = {(a["image_paths"][i], a["image_paths"][j]): o for (i, j), o in zip(a["pairs"], a["overlap"])}
    pb = {(b["image_paths"][i], b["image_paths"][j]): o for (i, j), o in zip(b["pairs"], b["overlap"])}
    assert pa.keys() == pb.keys()
    for k in pa:
        assert pa[k] == pytest.approx(pb[k], abs=1e-9) and 0.1 < pa[k] <= 0.9
    np.testing.assert_allclose(a["poses"], b["poses"], atol=1e-8)
    assert not any("view_004" in p for p in a["image_paths"])  # the view looking away overlaps nothing


def test_corrupt_and_missing_depth_are_reported_and_skipped(scene, tmp_path):
    src, _ = scene
    root = tmp_path / "root"
    shutil.copytree(src, root, ignore=shutil.ignore_patterns("*.npz"))
    depths = root / "synthetic" / "dense0" / "depths"
    (depths / "view_001.h5").write_bytes(b"this is not hdf5")
    (depths / "view_002.h5").unlink()
    report = prepare_megadepth(root, tmp_path / "i.npz", pairs_per_scene=20, overlap_range=(0.0, 1.0))
    reasons = {p.split("/")[-1]: r for p, r in report["skipped"]}
    assert reasons == {"view_001.h5": "corrupt depth file", "view_002.h5": "depth file missing"}
    idx = read_index(tmp_path / "i.npz")
    assert not any(n in p for p in idx["image_paths"] for n in ("view_001", "view_002"))
    assert len(idx["pairs"]) > 0 and [list(x) for x in idx["skipped"]] == [list(x) for x in report["skipped"]]
    # the CLI reports them and still writes the index
    result = CliRunner().invoke(app, ["prepare", "megadepth", "--root", str(root), "--out", str(tmp_path / "c.npz"),
                                      "--overlap", "0.0", "1.0"])
    assert result.exit_code == 0, result.output
    assert "skipped" in result.output and "view_002.h5" in result.output and (tmp_path / "c.npz").is_file()


def test_depth_that_goes_bad_after_indexing_is_skipped_by_the_dataset(scene, tmp_path):
    src, index = scene
    root = tmp_path / "root"
    shutil.copytree(src, root)
    data = read_index(index)
    first = str(data["depth_paths"][data["pairs"][0][0]])
    (root / first).write_bytes(b"\x89HDF garbage")
    ds = MegaDepthDataset(index, root=root, long_side=160, num_keypoints=64)
    with pytest.warns(RuntimeWarning, match="skipped"):
        item = ds[0]
    assert ds.failures and "corrupt depth" in ds.failures[0][1]
    assert item["keypoints0"].shape == (64, 2)


def test_index_errors(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a SAM MegaDepth index"):
        read_index(bad)
    with pytest.raises(FileNotFoundError):
        read_index(tmp_path / "missing.npz")
    result = CliRunner().invoke(app, ["prepare", "megadepth", "--root", str(tmp_path), "--out", str(tmp_path / "o.npz")])
    assert result.exit_code == 1 and "no scene" in result.output and "Traceback" not in result.output


def test_pickled_scene_info_needs_trust(tmp_path):
    """D2-Net's scene_info stores object arrays (None for images without depth): loaded only when trusted."""
    n = 3
    data = {"image_paths": np.array(["a.jpg", None, "c.jpg"], dtype=object),
            "depth_paths": np.array(["a.h5", None, "c.h5"], dtype=object),
            "intrinsics": np.array([np.eye(3)] * n, dtype=object), "poses": np.array([np.eye(4)] * n, dtype=object),
            "overlap_matrix": np.eye(n)}
    np.savez(tmp_path / "0000.npz", **data)
    with pytest.raises(ValueError, match="--trust-pickle"):
        load_scene_info(tmp_path / "0000.npz", tmp_path)
    info = load_scene_info(tmp_path / "0000.npz", tmp_path, trust_pickle=True, check_files=False)
    assert info.image_paths == ["a.jpg", "c.jpg"] and info.overlap.shape == (2, 2)
    result = CliRunner().invoke(app, ["prepare", "megadepth", "--root", str(tmp_path), "--scene-info", str(tmp_path),
                                      "--out", str(tmp_path / "o.npz")])
    assert result.exit_code == 1 and "--trust-pickle" in result.output


# ---------------------------------------------------------------- ground truth
def test_gt_on_identical_views_is_the_identity():
    rng = np.random.default_rng(0)
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    depth = np.full((48, 64), 5.0, np.float32)
    depth[:, :8] = 0  # unknown depth: ignored
    kpts = rng.uniform(0, [63, 47], (40, 2))
    gt0, gt1 = depth_ground_truth(kpts, kpts, depth, depth, K, K, np.eye(4), (64, 48), (64, 48))
    known = kpts[:, 0] >= 9
    assert (gt0[known] == np.arange(40)[known]).all() and (gt1[known] == np.arange(40)[known]).all()
    assert (gt0[kpts[:, 0] < 7] == -2).all()


def test_gt_translation_on_a_fronto_parallel_plane():
    """Camera 1 moved 0.5 along x in front of a plane at z = 5: image shift f * 0.5 / 5 = -10 px."""
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    depth = np.full((80, 100), 5.0, np.float32)
    T = np.eye(4)
    T[0, 3] = -0.5
    k0 = np.array([[30.0, 40.0], [50.0, 20.0], [60.0, 60.0], [5.0, 40.0]])
    k1 = np.array([[20.0, 40.0], [40.0, 20.0], [57.0, 66.0], [90.0, 10.0]])  # 2 exact, 1 far off, 1 unrelated
    p, valid, vis = project(k0, depth, K, K, T, depth, (100, 80))
    np.testing.assert_allclose(p[:2], k1[:2], atol=1e-9)
    assert not vis[3]  # leaves image 1
    gt0, gt1 = depth_ground_truth(k0, k1, depth, depth, K, K, T, (100, 80), (100, 80))
    assert gt0.tolist() == [0, 1, -1, -1] and gt1[:2].tolist() == [0, 1]


def test_occlusion_by_depth_consistency():
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    d0 = np.full((80, 100), 5.0, np.float32)
    d1 = d0.copy()
    d1[30:50, 40:60] = 2.0  # something in front, seen only by camera 1
    p, valid, vis = project(np.array([[50.0, 40.0], [10.0, 10.0]]), d0, K, K, np.eye(4), d1, (100, 80))
    assert valid.all() and vis.tolist() == [False, True]


def test_gt_matches_reproject_consistently(scene):
    out, index = scene
    ds = MegaDepthDataset(index, long_side=320, num_keypoints=512)
    best = int(np.argmax(ds.data["overlap"]))
    item = ds[best]
    k0, k1 = item["keypoints0"].numpy().astype(np.float64), item["keypoints1"].numpy().astype(np.float64)
    g0, g1 = item["gt_matches0"].numpy(), item["gt_matches1"].numpy()
    a, b = ds.pairs[best]
    d0 = read_depth(out / str(ds.data["depth_paths"][a]))
    d1 = read_depth(out / str(ds.data["depth_paths"][b]))
    K0, K1, T = item["K0"].numpy().astype(np.float64), item["K1"].numpy().astype(np.float64), item["T_0to1"].numpy().astype(np.float64)
    np.testing.assert_allclose(K0, pixel_K(ds.data["intrinsics"][a]), atol=1e-4)  # no resize at 320 px
    pos = np.nonzero(g0 >= 0)[0]
    assert len(pos) > 30
    assert (g1[g0[pos]] == pos).all() and ((g1 >= 0).sum() == len(pos))
    p01, _, vis0 = project(k0, d0, K0, K1, T, d1, SIZE)
    p10, _, vis1 = project(k1, d1, K1, K0, np.linalg.inv(T), d0, SIZE)
    e01 = np.linalg.norm(p01[pos] - k1[g0[pos]], axis=1)
    e10 = np.linalg.norm(p10[g0[pos]] - k0[pos], axis=1)
    assert vis0[pos].all() and vis1[g0[pos]].all() and (e01 < 3).all() and (e10 < 3).all()
    # no half-pixel bias: residuals of the positives are centred
    assert np.abs((p01[pos] - k1[g0[pos]]).mean(0)).max() < 0.3 and np.median(e01) < 1.0
    # unmatched keypoints project far from every keypoint of the other image
    neg = np.nonzero(g0 == -1)[0]
    assert len(neg) > 0
    d = np.linalg.norm(np.nan_to_num(p01[neg], posinf=1e9)[:, None] - k1[None], axis=-1).min(1)
    assert (d > 5).all()


def test_dataset_feeds_the_model(scene):
    from sam import SAM
    from sam.config import load_config

    _, index = scene
    cfg = load_config("configs/megadepth.yaml", ["data.megadepth.long_side=160", "data.megadepth.num_keypoints=128"])
    ds = build_dataset(index, cfg, max_pairs=2)
    assert len(ds) == 2 and ds.attrs["descriptor_dim"] == 128 and ds.attrs["features"] == "rootsift"
    batch = collate([ds[0], ds[1]])
    assert batch["keypoints0"].shape == (2, 128, 2) and batch["T_0to1"].shape == (2, 4, 4)
    torch.manual_seed(0)
    model = SAM(input_dim=128, descriptor_dim=32, n_layers=1, num_heads=2, sinkhorn_iterations=5)
    loss = model.loss(model(to_model_input(batch)), batch)["total"].mean()
    assert torch.isfinite(loss)
    loss.backward()
    with pytest.raises(ValueError, match="unknown data.format"):
        build_dataset(index, {"data": {"format": "nope"}})


def test_feature_cache_gives_the_same_items(scene, tmp_path):
    _, index = scene
    cache = tmp_path / "features.h5"
    report = cache_features(index, cache, long_side=200, num_keypoints=100)
    assert report["failed"] == [] and report["images"] == len(set(read_index(index)["image_paths"]))
    live = MegaDepthDataset(index, long_side=200, num_keypoints=100, max_pairs=1)[0]
    cached = MegaDepthDataset(index, long_side=200, num_keypoints=100, max_pairs=1, cache=cache)[0]
    np.testing.assert_allclose(cached["keypoints0"].numpy(), live["keypoints0"].numpy(), atol=1e-3)
    assert torch.equal(cached["gt_matches0"], live["gt_matches0"])
    # SIFT's sizes and orientations survive the cache (model.scale_ori trains on them)
    np.testing.assert_allclose(cached["scales0"].numpy(), live["scales0"].numpy(), rtol=1e-4)
    assert torch.equal(cached["oris0"], live["oris0"])
    with pytest.raises(ValueError, match="feature cache"):
        MegaDepthDataset(index, long_side=320, num_keypoints=100, cache=cache)


def test_overlap_matrix_without_scipy(monkeypatch):
    import builtins
    import sys

    real_import = builtins.__import__

    def no_scipy(name, *args, **kwargs):
        if name.startswith("scipy"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    sets = [[1, 2, 3, 4], [3, 4, 5], [9], []]
    expected = overlap_matrix(sets)
    monkeypatch.setattr(builtins, "__import__", no_scipy)
    for mod in [m for m in sys.modules if m.startswith("scipy")]:
        monkeypatch.delitem(sys.modules, mod)
    np.testing.assert_array_equal(overlap_matrix(sets), expected)


def test_depth_pair_file_holds_the_dataset_items_and_mixes_with_homography_pairs(scene, tmp_path, photo_dir):
    from sam.data.pairs import PairDataset
    from sam.data.prepare import prepare_homography

    root, index = scene
    out = tmp_path / "depth.h5"
    r = CliRunner().invoke(app, ["prepare", "depth-pairs", "--index", str(index), "--out", str(out),
                                 "--features", "rootsift", "--num-keypoints", "96", "--long-side", "200"])
    assert r.exit_code == 0, r.output
    live = MegaDepthDataset(index, long_side=200, num_keypoints=96)
    stored = PairDataset(out)
    assert len(stored) == len(live) and stored.attrs["format"] == "depth"
    for i in (0, len(live) - 1):
        a, b = live[i], stored[i]
        for k in ("keypoints0", "keypoints1", "scores1", "gt_matches0", "gt_matches1", "T_0to1", "K1", "image_size1"):
            np.testing.assert_array_equal(b[k].numpy(), a[k].numpy(), err_msg=k)
        np.testing.assert_allclose(b["descriptors0"].numpy(), a["descriptors0"].numpy(), atol=2e-3)  # float16
    again = CliRunner().invoke(app, ["prepare", "depth-pairs", "--index", str(index), "--out", str(out)])
    assert again.exit_code != 0 and "exists" in again.output  # never overwritten without --overwrite

    homography = tmp_path / "h.h5"
    prepare_homography([photo_dir], homography, 4, num_keypoints=96)
    mix = build_dataset([str(homography), str(out)], {"data": {}})
    assert len(mix) == 4 + len(live) and mix.attrs["descriptor_dim"] == 128
    np.testing.assert_array_equal(mix[4]["gt_matches0"].numpy(), stored[0]["gt_matches0"].numpy())
    batch = collate([mix[0], mix[4]])  # a mixed batch keeps the shared keys only
    assert "H_0to1" not in batch and "T_0to1" not in batch and batch["gt_matches0"].shape == (2, 96)
    torch.manual_seed(0)
    from sam import SAM

    model = SAM(input_dim=128, descriptor_dim=32, n_layers=1, num_heads=2, sinkhorn_iterations=5)
    loss = model.loss(model(to_model_input(batch)), batch)["total"].mean()
    assert torch.isfinite(loss)
    run = tmp_path / "run"  # training on both files, validating on the depth pairs (F1 of the GT matches)
    r = CliRunner().invoke(app, ["train", "--config", "configs/tiny.yaml", "--data", str(homography), "--data", str(out),
                                 "--val", str(out), "--out", str(run), "--max-steps", "4", "--quiet"])
    assert r.exit_code == 0, r.output
    assert __import__("yaml").safe_load((run / "config.yaml").read_text())["data"]["train"] == [str(homography), str(out)]
    assert any("f1" in line for line in (run / "metrics.jsonl").read_text().splitlines())
    aliked = tmp_path / "aliked.h5"
    with __import__("h5py").File(aliked, "w") as f:  # a part with other descriptors is refused
        f.attrs.update(schema_version=1, features="aliked", descriptor_dim=128)
        f.create_group("pairs").create_group("0").create_dataset("x", data=[0])
    with pytest.raises(ValueError, match="mixes features"):
        build_dataset([str(out), str(aliked)], {"data": {}})
