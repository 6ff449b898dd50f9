"""Pair augmentation (sam.data.augment): every transform keeps the ground truth exact."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sam.data.augment import (augment_pairs, check_conf, default_conf, flip_images, kept_count, noise_descriptors,
                              subset_keypoints, swap_images)
from sam.data.pairs import PairDataset, collate

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"


def _project(H: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    p = torch.cat([pts.double(), torch.ones(len(pts), 1, dtype=torch.float64)], 1) @ H.double().T
    return p[:, :2] / p[:, 2:]


def _match_coordinates(item: dict) -> set:
    """The GT matches as a set of rounded coordinate pairs (independent of indices)."""
    gt = item["gt_matches0"]
    i = torch.nonzero(gt >= 0).squeeze(1)
    a, b = item["keypoints0"][i], item["keypoints1"][gt[i]]
    return {tuple(np.round(np.r_[p.numpy(), q.numpy()], 3)) for p, q in zip(a, b)}


def _reprojection(item: dict) -> torch.Tensor:
    gt = item["gt_matches0"]
    i = torch.nonzero(gt >= 0).squeeze(1)
    return (_project(item["H_0to1"], item["keypoints0"][i]) - item["keypoints1"][gt[i]].double()).norm(dim=1)


def _with_teacher(item: dict, k: int = 4) -> dict:
    """Teacher-like labels: the GT partner first, then the next indices (enough to check the remapping)."""
    item = dict(item)
    for i in (0, 1):
        gt, n = item[f"gt_matches{i}"], item[f"keypoints{1 - i}"].shape[0]
        base = torch.where(gt >= 0, gt, torch.zeros_like(gt))
        idx = (base[:, None] + torch.arange(k)[None]) % n
        idx[gt == -2] = -1
        item[f"teacher_idx{i}"] = idx
        item[f"teacher_logp{i}"] = torch.log_softmax(torch.randn(len(gt), k + 1), -1)
    return item


@pytest.fixture
def pairs(tiny_pairs):
    d = PairDataset(tiny_pairs[0])
    return [d[i] for i in range(6)]


def test_swap_exchanges_the_images_and_inverts_the_homography(pairs):
    for item in pairs:
        s = swap_images(_with_teacher(item))
        assert torch.equal(s["keypoints0"], item["keypoints1"]) and torch.equal(s["gt_matches1"], item["gt_matches0"])
        assert torch.equal(s["teacher_idx0"], _with_teacher(item)["teacher_idx1"])
        assert _reprojection(s).max() < 4.0  # the inverse homography maps image 1's points onto their partners
        assert torch.allclose(swap_images(s)["H_0to1"], item["H_0to1"], atol=1e-9)


def test_flip_keeps_the_homography_consistent_with_the_matches(pairs):
    for item in pairs:
        f = flip_images(item)
        assert torch.allclose(_reprojection(f), _reprojection(item), atol=1e-3)
        W = float(item["image_size"][0])
        assert torch.allclose(f["keypoints0"][:, 0], W - item["keypoints0"][:, 0])
        assert torch.equal(f["gt_matches0"], item["gt_matches0"])


def test_keypoint_subset_keeps_exactly_the_matches_whose_both_ends_survive(pairs):
    g = torch.Generator().manual_seed(0)
    for item in pairs:
        item = _with_teacher(item)
        M, N = item["keypoints0"].shape[0], item["keypoints1"].shape[0]
        keep0 = torch.randperm(M, generator=g)[: M * 2 // 3].sort().values
        keep1 = torch.randperm(N, generator=g)[: N // 2].sort().values
        s = subset_keypoints(item, keep0, keep1)
        assert s["keypoints0"].shape[0] == len(keep0) and s["descriptors1"].shape[0] == len(keep1)
        kept0, kept1 = set(keep0.tolist()), set(keep1.tolist())
        gt = item["gt_matches0"]
        expected = {i for i in kept0 if gt[i] >= 0 and int(gt[i]) in kept1}
        assert len(expected) > 0
        kp0, kp1 = item["keypoints0"], item["keypoints1"]
        assert _match_coordinates(s) == {tuple(np.round(np.r_[kp0[i].numpy(), kp1[gt[i]].numpy()], 3)) for i in expected}
        assert int((s["gt_matches0"] >= 0).sum()) == len(expected)
        # partners dropped: unmatched; ignored stays ignored
        old = gt[keep0]
        assert torch.equal(s["gt_matches0"] == -2, old == -2)
        assert bool((s["gt_matches0"][(old >= 0) & (s["gt_matches0"] < 0)] == -1).all())
        # the two sides agree
        j = torch.nonzero(s["gt_matches0"] >= 0).squeeze(1)
        assert torch.equal(s["gt_matches1"][s["gt_matches0"][j]], j)
        # teacher entries point at the same keypoints as before, or are removed
        t_old, t_new = item["teacher_idx0"][keep0], s["teacher_idx0"]
        ok = t_new >= 0
        assert torch.equal(s["keypoints1"][t_new[ok]], item["keypoints1"][t_old[ok]])
        dropped = (t_old >= 0) & ~torch.isin(t_old, keep1)
        assert torch.equal(~ok, dropped | (t_old < 0))
        assert torch.equal(s["teacher_logp0"], item["teacher_logp0"][keep0])


def test_augment_pairs_is_a_function_of_the_generator_and_collates(pairs):
    conf = {**default_conf, "enabled": True, "swap": 0.5, "keep_keypoints": [0.5, 0.9], "flip": 0.5}
    a = augment_pairs(pairs, conf, torch.Generator().manual_seed(3))
    b = augment_pairs(pairs, conf, torch.Generator().manual_seed(3))
    batch = collate(a)
    assert batch["keypoints0"].shape[1] < pairs[0]["keypoints0"].shape[0]
    for x, y in zip(a, b):
        assert all(torch.equal(x[k], y[k]) for k in x)
    for item in a:
        assert _reprojection(item).max() < 4.0
    off = augment_pairs(pairs, {**conf, "enabled": False}, torch.Generator())
    assert off is pairs


def test_descriptor_noise_keeps_norms_and_geometry_and_moves_descriptors_by_its_strength(pairs):
    for item in pairs:
        for strength in (0.0, 0.5):
            n = noise_descriptors(item, strength, torch.Generator().manual_seed(0))
            for i in (0, 1):
                d, e = item[f"descriptors{i}"].float(), n[f"descriptors{i}"].float()
                assert n[f"descriptors{i}"].dtype == item[f"descriptors{i}"].dtype
                assert torch.allclose(e.norm(dim=-1), d.norm(dim=-1), atol=1e-2)
                real = d.norm(dim=-1) > 0
                cos = torch.nn.functional.cosine_similarity(d[real], e[real], dim=-1)
                if strength == 0:
                    assert torch.allclose(cos, torch.ones_like(cos), atol=1e-3)
                else:  # noise of norm 0.5 |d| leaves cos about 1 / sqrt(1 + 0.25) = 0.89 in high dimension
                    assert 0.8 < cos.mean() < 0.97
                assert torch.equal(n[f"keypoints{i}"], item[f"keypoints{i}"])
                assert torch.equal(n[f"gt_matches{i}"], item[f"gt_matches{i}"])


def test_kept_counts_are_whole_multiples_so_batch_shapes_repeat():
    """keep_multiple 32 on 512 keypoints kept at [0.7, 1]: six batch sizes instead of ~150 (each new shape costs
    oneDNN a kernel compilation), the nearest multiple of each drawn count, never more than all nor fewer than one."""
    draws = torch.linspace(0.7, 1.0, 301).tolist()
    assert {kept_count(512, f, 32) for f in draws} == {352, 384, 416, 448, 480, 512}
    assert len({kept_count(512, f, 1) for f in draws}) > 150
    for total, f in ((512, 0.8), (500, 0.999), (20, 0.5), (5, 0.01), (1000, 0.7)):
        k = kept_count(total, f, 32)
        assert 1 <= k <= total and (k % 32 == 0 or k == total)
        assert abs(k - total * f) <= 16 or k in (total, 32)
    assert kept_count(512, 0.8) == round(0.8 * 512)  # multiple 1: the drawn count itself


@pytest.mark.parametrize("bad", [{"keep_keypoints": [0.0, 1.0]}, {"keep_keypoints": [0.9, 0.5]}, {"swap": 1.5},
                                 {"descriptor_noise": -0.1}, {"keep_multiple": 0}, {"keep_multiple": 1.5}])
def test_bad_augment_config_is_refused(bad):
    conf = {**default_conf, "enabled": True, "swap": 0.5, "keep_keypoints": [1.0, 1.0], "flip": 0.0, **bad}
    with pytest.raises(ValueError, match="data.augment"):
        check_conf(conf)


def _losses(run: Path) -> dict:
    return {m["step"]: m["loss"] for m in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "loss" in m}


def test_training_with_augmentation_resumes_exactly(tiny_pairs, tmp_path):
    train, val = tiny_pairs
    aug = ["--set", "data.augment.enabled=true", "--set", "data.augment.keep_keypoints=[0.5,0.9]",
           "--set", "data.augment.flip=0.5", "--set", "train.val_every=1000", "--set", "train.log_every=1"]

    def cmd(out, *extra):
        return [sys.executable, "-m", "samcli.main", "train", "--config", str(TINY), "--data", str(train), "--val",
                str(val), "--out", str(out), "--quiet", "--set", "train.num_threads=1", *aug, *extra]

    subprocess.run(cmd(tmp_path / "ref", "--max-steps", "6"), check=True, capture_output=True, cwd=ROOT)
    subprocess.run(cmd(tmp_path / "cut", "--max-steps", "3"), check=True, capture_output=True, cwd=ROOT)
    subprocess.run(cmd(tmp_path / "cut", "--max-steps", "6", "--resume"), check=True, capture_output=True, cwd=ROOT)
    plain = tmp_path / "plain"
    subprocess.run(cmd(plain, "--max-steps", "2", "--set", "data.augment.enabled=false"), check=True,
                   capture_output=True, cwd=ROOT)
    a, b = _losses(tmp_path / "ref"), _losses(tmp_path / "cut")
    assert sorted(a) == sorted(b) == list(range(1, 7))
    for s in a:
        assert a[s] == pytest.approx(b[s], rel=1e-6, abs=1e-7), s
    assert _losses(plain)[1] != pytest.approx(a[1], rel=1e-6)  # the augmentation changed the batches


def test_swapped_pair_file_holds_the_swapped_pairs_and_the_tool_refuses_bad_input(tiny_pairs, tmp_path):
    src, out = tiny_pairs[1], tmp_path / "val_swapped.h5"
    tool = [sys.executable, str(ROOT / "tools" / "swap_pairs.py")]
    r = subprocess.run([*tool, str(src), str(out)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    a, b = PairDataset(src), PairDataset(out)
    assert len(a) == len(b)
    for i in range(len(a)):
        expected, got = swap_images(a[i]), b[i]
        assert set(expected) == set(got)
        for k in expected:
            assert torch.allclose(expected[k].double(), got[k].double(), atol=1e-9), k
    for args in ([str(src), str(out)], [str(tmp_path / "missing.h5"), str(tmp_path / "x.h5")]):  # exists / missing
        r = subprocess.run([*tool, *args], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode != 0 and r.stderr.count("\n") == 1 and r.stderr.startswith("error:"), r.stderr
    pairs_txt = tmp_path / "pairs.txt"
    pairs_txt.write_text("a.png b.png 0 1 " + " ".join(["1", "0", "2", "0", "1", "3", "0", "0", "1"] * 2)
                         + " 0 -1 0 0.5 1 0 0 0 0 0 1 0.2 0 0 0 1\n")
    r = subprocess.run([*tool, str(pairs_txt), str(tmp_path / "sw.txt")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    from sam.eval.pose import read_pose_pairs

    (p,), (q,) = read_pose_pairs(pairs_txt), read_pose_pairs(tmp_path / "sw.txt")
    assert (q.name0, q.name1, q.rot0, q.rot1) == ("b.png", "a.png", 1, 0)
    assert np.allclose(q.T_0to1 @ p.T_0to1, np.eye(4))
