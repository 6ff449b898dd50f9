"""Recombined views (sam.data.views): the file's own pairs reproduced exactly, new pairs with true geometry."""
import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from sam.config import load_config
from sam.data import build_dataset
from sam.data.homography import PRESETS
from sam.data.pairs import PairDataset
from sam.data.prepare import prepare_homography
from sam.data.views import ViewPairDataset, sampler_config, view_homographies
from samcli.main import app

from test_train import TINY


def _strip_view_geometry(path):
    """An older pair file: the same pairs without H_src0/1."""
    with h5py.File(path, "a") as f:
        for g in f["pairs"].values():
            del g["H_src0"], g["H_src1"]


def test_the_files_own_pairs_come_back_unchanged(tiny_pairs):
    train, _ = tiny_pairs
    views, pairs = ViewPairDataset(train), PairDataset(train)
    own = [i for i, (a, b, _) in enumerate(views.plan) if a[0] == b[0]]
    assert len(own) == len(pairs) and len(views) > len(pairs), "recombination adds pairs and keeps the file's"
    for i in own:
        item, ref = views[i], pairs[pairs.keys.index(views.plan[i][0][0])]
        for key in ("keypoints0", "keypoints1", "descriptors0", "descriptors1", "scores1", "gt_matches0", "gt_matches1"):
            assert torch.equal(item[key], ref[key]), key
        assert torch.allclose(item["H_0to1"], ref["H_0to1"], rtol=1e-9, atol=1e-9)


def test_redrawn_view_geometry_equals_the_stored_one(tiny_pairs, tmp_path):
    train, _ = tiny_pairs
    old = tmp_path / "old.h5"
    shutil.copyfile(train, old)
    _strip_view_geometry(old)
    with h5py.File(train, "r") as f, h5py.File(old, "r") as g:
        keys = sorted(f["pairs"])
        stored, redrawn = view_homographies(f, keys), view_homographies(g, keys)
    for k in keys:
        for a, b in zip(stored[k], redrawn[k]):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert len(ViewPairDataset(old)) == len(ViewPairDataset(train))


def test_recombined_pairs_show_the_same_photo_content(photo_dir, tmp_path):
    """Views of two different draws: H_a_to_b carries view a's pixels onto view b's (no photometric change)."""
    prepare_homography([photo_dir], tmp_path / "t.h5", 12, num_keypoints=64, seed=3, store_images=True,
                       cfg=replace(PRESETS["train"], photometric=0.0), min_texture=10)
    views = ViewPairDataset(tmp_path / "t.h5", min_overlap=0.3)
    cross = [i for i, (a, b, _) in enumerate(views.plan) if a[0] != b[0]]
    assert cross, "some draws share a photo"
    with h5py.File(tmp_path / "t.h5", "r") as f:
        for i in cross[:6]:
            (ka, ia), (kb, ib), H = views.plan[i]
            img_a, img_b = f["pairs"][ka][f"image{ia}"][()], f["pairs"][kb][f"image{ib}"][()]
            inside = cv2.warpPerspective(np.ones_like(img_a), H, (640, 480), flags=cv2.INTER_NEAREST) > 0
            inside = cv2.erode(inside.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            warped = cv2.warpPerspective(img_a, H, (640, 480)).astype(np.float32)
            err = np.abs(warped - img_b)[inside].mean()
            shifted = np.abs(np.roll(warped, 8, axis=1) - img_b)[inside].mean()
            assert err < 6 and err < 0.5 * shifted, (err, shifted)
            # its ground truth is the file's own: matched keypoints reproject within 3 px
            item = views[i]
            pos = torch.nonzero(item["gt_matches0"] >= 0)[:, 0]
            k0 = torch.cat([item["keypoints0"][pos], torch.ones(len(pos), 1)], 1).double() @ item["H_0to1"].T
            d = (k0[:, :2] / k0[:, 2:] - item["keypoints1"][item["gt_matches0"][pos]].double()).norm(dim=1)
            assert (d < 3).all()


def test_filters_bound_overlap_and_scale(tiny_pairs):
    train, _ = tiny_pairs
    everything = ViewPairDataset(train, min_overlap=0.0, max_scale_change=1e9)
    assert len(ViewPairDataset(train, min_overlap=1.01)) == everything.num_draws, "only the file's own pairs"
    default = ViewPairDataset(train)
    assert everything.num_draws < len(default) <= len(everything)


def test_a_missing_photo_or_changed_sampler_is_refused_in_one_line(photo_dir, tmp_path):
    photos = tmp_path / "photos"
    shutil.copytree(photo_dir, photos)
    prepare_homography([photos], tmp_path / "t.h5", 8, num_keypoints=32, seed=0, min_texture=10)
    _strip_view_geometry(tmp_path / "t.h5")
    changed = tmp_path / "changed.h5"
    shutil.copyfile(tmp_path / "t.h5", changed)
    with h5py.File(changed, "a") as f:
        f.attrs["sampler"] = json.dumps(replace(sampler_config(f.attrs), max_angle=5.0).to_dict())
    with pytest.raises(ValueError, match="cannot recover the view geometry of pair .* the sampler changed"):
        ViewPairDataset(changed)
    with h5py.File(tmp_path / "t.h5", "r") as f:
        source = f["pairs"][sorted(f["pairs"])[0]].attrs["source"]
    Path(source).unlink()
    with pytest.raises(FileNotFoundError, match="cannot recover the view geometry: image not found"):
        ViewPairDataset(tmp_path / "t.h5")


def test_training_on_recombined_views(tiny_pairs, tmp_path):
    train, val = tiny_pairs
    r = CliRunner().invoke(app, ["train", "--config", str(TINY), "--data", str(train), "--val", str(val), "--out",
                                 str(tmp_path / "run"), "--max-steps", "3", "--quiet", "--set", "data.recombine.enabled=true"])
    assert r.exit_code == 0, r.output
    assert "enabled: true" in (tmp_path / "run" / "config.yaml").read_text()
    cfg = load_config(TINY, ["data.recombine.enabled=true", "data.format=megadepth"])
    with pytest.raises(ValueError, match="data.recombine needs data.format pairs"):
        build_dataset(train, cfg, recombine=True)
