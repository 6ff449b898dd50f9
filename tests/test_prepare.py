"""Homography pair synthesis: ground truth geometry, determinism, padding, split by source, errors."""
import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from sam.data.homography import PRESETS, sample_pair_geometry
from sam.data.prepare import prepare_homography, source_group, split_by_source
from sam.features import build_extractor
from sam.geometry import symmetric_reprojection_distance, warp_points
from samcli.main import app

from conftest import textured_photo


def _pairs(path):
    with h5py.File(path, "r") as f:
        return {k: {d: f["pairs"][k][d][()] for d in f["pairs"][k]} | {"source": f["pairs"][k].attrs["source"]}
                for k in f["pairs"]}


def test_schema_and_ground_truth_geometry(tiny_pairs):
    train, _ = tiny_pairs
    with h5py.File(train, "r") as f:
        assert f.attrs["schema_version"] == 1 and f.attrs["features"] == "rootsift" and f.attrs["num_keypoints"] == 64
    pairs = _pairs(train)
    assert len(pairs) > 0
    n_pos = 0
    for p in pairs.values():
        assert p["H_0to1"].shape == (3, 3) and p["keypoints0"].shape == (64, 2) and p["descriptors0"].shape == (64, 128)
        gt0, gt1, H = p["gt_matches0"], p["gt_matches1"], p["H_0to1"]
        dist = symmetric_reprojection_distance(p["keypoints0"], p["keypoints1"], H)
        pos = np.nonzero(gt0 >= 0)[0]
        n_pos += len(pos)
        # every positive reprojects < 3 px, and the two directions agree
        assert (dist[pos, gt0[pos]] < 3).all()
        assert (gt1[gt0[pos]] == pos).all()
        assert ((gt1 >= 0).sum() == len(pos))
        # no keypoint matched twice
        assert len(np.unique(gt0[pos])) == len(pos)
        # unmatched keypoints have no partner within 5 px (so none within 3 px)
        unmatched0 = gt0 == -1
        assert (dist[unmatched0].min(1) > 5).all() if unmatched0.any() else True
        unmatched1 = gt1 == -1
        assert (dist[:, unmatched1].min(0) > 5).all() if unmatched1.any() else True
        assert set(np.unique(gt0)) <= set(range(64)) | {-1, -2}
    assert n_pos > 20 * len(pairs) / 4, "textured photos should give matchable pairs"


def test_warp_matches_pixels():
    """H_0to1 maps view-0 pixels onto the same photo content in view 1."""
    import cv2

    photo = textured_photo(7)
    rng = np.random.default_rng(0)
    H0, H1, H01 = sample_pair_geometry((photo.shape[1], photo.shape[0]), PRESETS["hard"], rng)
    img0 = cv2.warpPerspective(photo, H0, (640, 480))
    back = cv2.warpPerspective(cv2.warpPerspective(photo, H1, (640, 480)), np.linalg.inv(H01), (640, 480))
    valid = cv2.warpPerspective(np.ones_like(photo), H1, (640, 480))
    valid = cv2.warpPerspective(valid, np.linalg.inv(H01), (640, 480), flags=cv2.INTER_NEAREST) > 0
    valid = cv2.erode(valid.astype(np.uint8), np.ones((9, 9))) > 0
    assert valid.mean() > 0.1
    err = np.abs(img0.astype(float) - back.astype(float))[valid].mean()
    assert err < 12, err
    assert np.allclose(warp_points(np.array([[0.0, 0.0]]), np.eye(3)), 0)


def test_hard_preset_reaches_strong_warps():
    rng = np.random.default_rng(1)
    cfg = PRESETS["hard"]
    angles, scales = [], []
    for _ in range(200):
        _, _, H = sample_pair_geometry((1600, 1200), cfg, rng)
        A = H[:2, :2] / H[2, 2]
        angles.append(abs(np.degrees(np.arctan2(A[1, 0], A[0, 0]))))
        scales.append(np.sqrt(abs(np.linalg.det(A))))
    assert max(angles) > 40 and max(scales) > 1.5 and min(scales) < 0.7


def test_determinism_by_seed(photo_dir, tmp_path):
    a = prepare_homography([photo_dir], tmp_path / "a.h5", 6, num_keypoints=32, seed=3, min_texture=10)
    prepare_homography([photo_dir], tmp_path / "b.h5", 6, num_keypoints=32, seed=3, min_texture=10, workers=2)
    prepare_homography([photo_dir], tmp_path / "c.h5", 6, num_keypoints=32, seed=4, min_texture=10)
    pa, pb, pc = _pairs(tmp_path / "a.h5"), _pairs(tmp_path / "b.h5"), _pairs(tmp_path / "c.h5")
    assert pa.keys() == pb.keys()
    for k in pa:
        for d in ("H_0to1", "H_src0", "H_src1", "keypoints0", "keypoints1", "descriptors1", "gt_matches0"):
            assert np.array_equal(pa[k][d], pb[k][d]), (k, d)
    assert any(not np.allclose(pa[k]["H_0to1"], pc[k]["H_0to1"]) for k in pa if k in pc)
    assert a["train"]["pairs"] == 6


def test_padding_with_random_keypoints():
    flat = np.full((480, 640), 128, np.uint8)
    flat[200:260, 300:360] = 30  # one blob: a handful of keypoints
    feats = build_extractor("rootsift", 100).extract(flat, pad_to=100, rng=np.random.default_rng(0))
    assert len(feats) == 100 and feats.descriptors.shape == (100, 128)
    assert (feats.scores == 0).sum() >= 90 and feats.scores.max() <= 1.0
    assert np.isfinite(feats.descriptors).all()
    assert np.allclose(np.linalg.norm(feats.descriptors, axis=1), 1, atol=1e-3)


def test_split_by_source_keeps_variants_together(tiny_pairs):
    train, val = tiny_pairs
    groups_train = {source_group(__import__("pathlib").Path(p["source"])) for p in _pairs(train).values()}
    groups_val = {source_group(__import__("pathlib").Path(p["source"])) for p in _pairs(val).values()}
    assert groups_val and groups_train and not groups_train & groups_val
    from pathlib import Path

    imgs = [Path(f"/x/Kay/contents/images/{r}.png") for r in ("1920x1080", "5120x2880")] + \
           [Path(f"/y/wood-{s}.webp") for s in "dl"]
    assert len({source_group(p) for p in imgs}) == 2
    tr, va = split_by_source(imgs, 0.5, 0)
    assert {source_group(p) for p in tr}.isdisjoint({source_group(p) for p in va})


def test_cli_errors_and_overwrite(photo_dir, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["prepare", "homography", "--images", str(tmp_path / "missing"), "--out", str(tmp_path / "o.h5")])
    assert r.exit_code == 1 and "not found" in r.output and "Traceback" not in r.output
    empty = tmp_path / "empty"
    empty.mkdir()
    r = runner.invoke(app, ["prepare", "homography", "--images", str(empty), "--out", str(tmp_path / "o.h5")])
    assert r.exit_code == 1 and "no images" in r.output
    args = ["prepare", "homography", "--images", str(photo_dir), "--out", str(tmp_path / "o.h5"), "--num-pairs", "2",
            "--num-keypoints", "16", "--min-texture", "10"]
    assert runner.invoke(app, args).exit_code == 0
    before = (tmp_path / "o.h5").read_bytes()
    r = runner.invoke(app, args)
    assert r.exit_code == 1 and "--overwrite" in r.output
    assert (tmp_path / "o.h5").read_bytes() == before
    assert runner.invoke(app, args + ["--overwrite"]).exit_code == 0
    assert not list(tmp_path.glob(".o.h5.tmp*"))


def test_exclude_from_keeps_evaluation_photos_out_of_training(tiny_pairs, photo_dir, tmp_path):
    train, _ = tiny_pairs
    prepare_homography([photo_dir], tmp_path / "eval.h5", 4, num_keypoints=16, seed=5, min_texture=10,
                       exclude_from=[train])
    used = {p["source"] for p in _pairs(train).values()}
    held = {p["source"] for p in _pairs(tmp_path / "eval.h5").values()}
    from pathlib import Path

    assert held and not ({source_group(Path(p)) for p in held} & {source_group(Path(p)) for p in used})


def test_relabelling_at_other_radii(tiny_pairs):
    """PairDataset(ground_truth_px=...) recomputes the labels from H_0to1: at the prepared radii (3, 5) it gives the
    stored ones; without the ignore band (3, 3) the positives stay and every keypoint with no partner within 3 px
    but one within 5 px, ignored before, becomes unmatched."""
    from sam.data.pairs import PairDataset

    train, _ = tiny_pairs
    stored, same, tight = (PairDataset(train, ground_truth_px=px) for px in (None, (3.0, 5.0), (3.0, 3.0)))
    n_relabelled = 0
    for i in range(len(stored)):
        a, b, c = stored[i], same[i], tight[i]
        for k in ("gt_matches0", "gt_matches1"):
            assert torch.equal(a[k], b[k])
            assert torch.equal(a[k] >= 0, c[k] >= 0) and torch.equal(a[k][a[k] >= 0], c[k][c[k] >= 0])
            assert not ((a[k] == -1) & (c[k] != -1)).any()
        dist = symmetric_reprojection_distance(a["keypoints0"].numpy(), a["keypoints1"].numpy(), a["H_0to1"].numpy())
        in_band = (dist.min(1) >= 3) & (dist.min(1) <= 5)
        assert (c["gt_matches0"].numpy()[in_band] == -1).all()
        n_relabelled += int(((a["gt_matches0"] == -2) & (c["gt_matches0"] == -1)).sum())
    assert n_relabelled > 0, "the tiny pairs should have keypoints in the 3-5 px band"
    with pytest.raises(ValueError, match="positive <= negative"):
        PairDataset(train, ground_truth_px=(3.0, 2.0))


def test_ties_paired_by_descriptor():
    """Two keypoints at one position in each image (SIFT's orientation twins), the second of image 0 described like
    the first of image 1: by index the first twins pair up (and the second ones, not mutual, are ignored); by
    descriptor both twins pair with their look-alikes, and a keypoint with no twin keeps its label."""
    from sam.geometry import homography_ground_truth

    kpts0 = np.array([[10.0, 10.0], [10.0, 10.0], [50.0, 40.0]])
    kpts1 = kpts0 + 1.0
    H = np.array([[1.0, 0, 1.0], [0, 1.0, 1.0], [0, 0, 1.0]])
    desc = np.eye(3)
    desc0, desc1 = desc[[0, 1, 2]], desc[[1, 0, 2]]
    by_index = homography_ground_truth(kpts0, kpts1, H, 3.0, 3.0)
    by_descriptor = homography_ground_truth(kpts0, kpts1, H, 3.0, 3.0, desc0, desc1)
    assert by_index[0].tolist() == [0, -2, 2] and by_index[1].tolist() == [0, -2, 2]
    assert by_descriptor[0].tolist() == [1, 0, 2] and by_descriptor[1].tolist() == [1, 0, 2]


def test_relabelling_ties_by_descriptor(tiny_pairs):
    """PairDataset(ties_by_descriptor=True) on real RootSIFT pairs: a keypoint without a co-located twin on either
    side keeps its stored label, every positive among twins is its descriptor-best twin, and no positive is lost."""
    from sam.data.pairs import PairDataset

    train, _ = tiny_pairs
    stored, tied = PairDataset(train), PairDataset(train, ties_by_descriptor=True)
    n_twin_positives = 0
    for i in range(len(stored)):
        a, b = stored[i], tied[i]
        k0, k1 = a["keypoints0"].numpy(), a["keypoints1"].numpy()
        d0, d1 = a["descriptors0"].numpy(), a["descriptors1"].numpy()
        twins0 = (np.linalg.norm(k0[:, None] - k0[None], axis=-1) == 0).sum(1) > 1
        twins1 = (np.linalg.norm(k1[:, None] - k1[None], axis=-1) == 0).sum(1) > 1
        old, new = a["gt_matches0"].numpy(), b["gt_matches0"].numpy()
        alone = ~twins0 & ~(twins1[np.maximum(old, 0)] & (old >= 0)) & ~(twins1[np.maximum(new, 0)] & (new >= 0))
        assert (old[alone] == new[alone]).all()
        assert (new >= 0).sum() >= (old >= 0).sum()
        for j in np.nonzero(new >= 0)[0]:
            same_place = np.nonzero((k1 == k1[new[j]]).all(1))[0]
            if len(same_place) > 1:
                n_twin_positives += 1
                assert new[j] == same_place[np.argmax(d1[same_place] @ d0[j])]
        back = b["gt_matches1"].numpy()
        assert (back[new[new >= 0]] == np.nonzero(new >= 0)[0]).all() and (back >= 0).sum() == (new >= 0).sum()
    assert n_twin_positives > 0, "the tiny RootSIFT pairs should have orientation twins"
