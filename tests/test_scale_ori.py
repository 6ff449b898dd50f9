"""SIFT's keypoint size and orientation: extracted, stored, augmented, fed to the model (model.scale_ori)."""
import math

import cv2
import h5py
import numpy as np
import pytest
import torch

from sam.data.augment import flip_images, subset_keypoints, swap_images, swap_pair_file
from sam.data.pairs import PairDataset, collate, to_model_input
from sam.features import build_extractor
from sam.features.base import PAD_SCALE, Features, batch_input, pair_input
from sam.io import hloc
from sam.model.matcher import SAM
from sam.train.loop import initial_weights, parameter_groups

from conftest import textured_photo

SMALL = dict(input_dim=128, descriptor_dim=32, n_layers=2, num_heads=2, rotary=True, layer_type="sequential",
             sinkhorn_iterations=10)


def test_sift_gives_opencv_sizes_and_orientations_in_radians():
    img = textured_photo(3, (480, 360))
    f = build_extractor("rootsift", 200).extract(img)
    assert f.has_scale_ori and f.scales.shape == f.oris.shape == (len(f),)
    ref = cv2.SIFT_create(contrastThreshold=0.02).detect(img, None)
    ref_xy = np.array([k.pt for k in ref])
    ref_ori = np.radians([k.angle for k in ref]) % (2 * math.pi)
    ref_size = np.array([k.size for k in ref])
    for (x, y), s, o in zip(f.keypoints, f.scales, f.oris):
        same = (np.abs(ref_xy - [x, y]).max(1) < 1e-3) & (np.abs(np.angle(np.exp(1j * (ref_ori - o)))) < 1e-4)
        assert same.any() and ref_size[same][0] == pytest.approx(s)
    assert (f.oris >= 0).all() and (f.oris < 2 * math.pi).all()
    padded = build_extractor("rootsift", 200).extract(img[:40, :40], pad_to=16)
    real = padded.scores > 0
    assert (padded.scales[~real] == PAD_SCALE).all() and (padded.oris[~real] == 0).all()
    # resizing the keypoints back to another resolution scales the sizes with them; orientations stay
    half = f.scaled(0.5, 0.5, (240, 180))
    assert np.allclose(half.scales, f.scales * 0.5) and np.array_equal(half.oris, f.oris)


def test_orientations_follow_a_rotation_of_the_image():
    """Image rotated 90 degrees: the same points' orientations differ by 90 degrees (one sign for all)."""
    img = textured_photo(5, (400, 400))
    rot = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)  # (x, y) -> (H - 1 - y, x)
    sift = build_extractor("rootsift", 300)
    a, b = sift.extract(img), sift.extract(rot)
    mapped = np.stack([img.shape[0] - 1 - a.keypoints[:, 1], a.keypoints[:, 0]], 1)
    dist = np.linalg.norm(mapped[:, None] - b.keypoints[None], axis=-1)
    i, j = np.nonzero(dist < 0.5)
    assert len(i) > 50
    # twins share a position: pair each point with the partner of the closest orientation change
    diff = np.angle(np.exp(1j * (b.oris[j] - a.oris[i])))
    off = np.minimum(np.abs(diff - math.pi / 2), np.abs(diff + math.pi / 2))
    assert np.median(off) < math.radians(5)
    signs = np.sign(diff[off < math.radians(10)])
    assert abs(signs.mean()) > 0.9, "one rotation direction for all points"
    assert np.allclose(b.scales[j][off < math.radians(10)], a.scales[i][off < math.radians(10)], rtol=0.2)


def test_hloc_feature_files_keep_scales_and_orientations(tmp_path):
    f = build_extractor("rootsift", 64).extract(textured_photo(1, (320, 240)))
    with h5py.File(tmp_path / "features.h5", "w") as h:
        g = h.create_group("a.png")
        for k, v in hloc.features_to_datasets(f).items():
            g.create_dataset(k, data=v)
        g = h.create_group("b.png")  # another detector: no scales
        for k, v in hloc.features_to_datasets(Features(f.keypoints, f.scores, f.descriptors, f.image_size)).items():
            g.create_dataset(k, data=v)
        back, plain = Features(**hloc.read_feature_arrays(h, "a.png")), Features(**hloc.read_feature_arrays(h, "b.png"))
    assert np.array_equal(back.scales, f.scales) and np.array_equal(back.oris, f.oris)
    assert not plain.has_scale_ori
    batch = batch_input([f, back.select(np.arange(10))])
    assert batch["scales"].shape == (2, len(f)) and torch.equal(batch["oris"][1, :10], torch.from_numpy(f.oris[:10]))
    assert "scales" not in batch_input([f, plain]) and "scales" in pair_input(f, f)["image0"]


def test_prepared_pairs_store_them_and_augmentation_keeps_them_with_their_keypoints(photo_dir, tmp_path):
    from sam.data.prepare import prepare_homography

    prepare_homography([photo_dir], tmp_path / "p.h5", 4, num_keypoints=64, seed=0, min_texture=10)
    item = PairDataset(tmp_path / "p.h5")[0]
    for i in (0, 1):
        assert item[f"scales{i}"].shape == item[f"oris{i}"].shape == (64,)
    swapped = swap_images(item)
    assert torch.equal(swapped["oris0"], item["oris1"]) and torch.equal(swapped["scales1"], item["scales0"])
    keep0, keep1 = torch.tensor([3, 5, 9]), torch.tensor([0, 2])
    sub = subset_keypoints(item, keep0, keep1)
    assert torch.equal(sub["oris0"], item["oris0"][keep0]) and torch.equal(sub["scales1"], item["scales1"][keep1])
    flipped = flip_images(item)
    assert torch.allclose(torch.cos(flipped["oris0"]), -torch.cos(item["oris0"]), atol=1e-5)
    assert torch.allclose(torch.sin(flipped["oris0"]), torch.sin(item["oris0"]), atol=1e-5)
    assert torch.equal(flipped["scales0"], item["scales0"])
    inputs = to_model_input(collate([item, item]))
    assert inputs["image0"]["scales"].shape == (2, 64)
    swap_pair_file(tmp_path / "p.h5", tmp_path / "sw.h5")  # the file-level swap (tools/swap_pairs.py) too
    assert torch.equal(PairDataset(tmp_path / "sw.h5")[0]["scales0"], item["scales1"])


def _with_shapes(data, seed=0):
    g = torch.Generator().manual_seed(seed)
    for image in data.values():
        B, M = image["keypoints"].shape[:2]
        image["scales"] = 2 + 30 * torch.rand(B, M, generator=g)
        image["oris"] = 2 * math.pi * torch.rand(B, M, generator=g)
    return data


def test_weights_without_scale_ori_start_the_model_where_they_were(pair_factory, tmp_path):
    from sam.io.weights import save_weights

    torch.manual_seed(0)
    plain = SAM(SMALL).eval()
    save_weights(plain, tmp_path / "plain.safetensors")
    shaped = SAM({**SMALL, "scale_ori": True})
    shaped.load_state_dict(initial_weights(tmp_path / "plain.safetensors", shaped))
    shaped.eval()
    data = _with_shapes(pair_factory(M=24, dim=128)[0])
    with torch.no_grad():
        assert torch.equal(plain(data)["log_assignment"], shaped(data)["log_assignment"])
    # and training moves the new weights: their gradient is not zero
    shaped.train()
    shaped(data)["log_assignment"].logsumexp(-1).sum().backward()
    for module in (shaped.posenc.scale_ori, shaped.rotary.scale_ori):
        assert module.weight.grad.abs().sum() > 0
    # once they are not zero, the outputs depend on the shapes
    with torch.no_grad():
        shaped.posenc.scale_ori.weight.normal_()
    shaped.eval()
    other = _with_shapes(pair_factory(M=24, dim=128)[0], seed=1)
    with torch.no_grad():
        assert not torch.allclose(shaped(data)["log_assignment"], shaped(other)["log_assignment"])


def test_scale_ori_weights_refuse_features_without_shapes(pair_factory):
    model = SAM({**SMALL, "scale_ori": True}).eval()
    with pytest.raises(ValueError, match="scales and orientations"):
        with torch.no_grad():
            model(pair_factory(M=8, dim=128)[0])


def test_lr_scaling_groups():
    model = SAM({**SMALL, "scale_ori": True})
    named = list(model.named_parameters())
    groups = parameter_groups(named, 1e-4, 0.01, [[30, ["scale_ori"]]])
    scaled = [g for g in groups if g["lr"] == pytest.approx(3e-3)]
    assert {id(p) for g in scaled for p in g["params"]} == {id(model.posenc.scale_ori.weight),
                                                              id(model.rotary.scale_ori.weight)}
    assert groups[0]["lr"] == pytest.approx(1e-4) and groups[0]["weight_decay"] == 0.01
    assert sum(len(g["params"]) for g in groups) == len(named)
    assert len(parameter_groups(named, 1e-4, 0.01, [])) == 2
    # no weight decay: still matrices and the rest apart, as runs before lr_scaling had them (their checkpoints resume)
    plain = parameter_groups(named, 1e-4, 0.0, [])
    assert [len(g["params"]) for g in plain] == [sum(p.ndim >= 2 for _, p in named), sum(p.ndim < 2 for _, p in named)]
    for bad in ([[30, "scale_ori"]], [[0, ["scale_ori"]]], [["x", ["a"]]]):
        with pytest.raises(ValueError, match="lr_scaling takes"):
            parameter_groups(named, 1e-4, 0.01, bad)
    with pytest.raises(ValueError, match="no trainable parameter"):
        parameter_groups(named, 1e-4, 0.01, [[2, ["nothing_like_this"]]])


def test_samcli_train_adds_scale_ori_to_plain_weights(tiny_pairs, tmp_path):
    """`samcli train --set model.scale_ori=true` from weights without it: the run starts at them (lr 0 on the rest
    keeps them exactly) and trains the new input weights at their lr_scaling rate; a bad rule is one error line."""
    from pathlib import Path

    from typer.testing import CliRunner

    from sam.model import load_sam
    from samcli.main import app

    tiny = Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"
    train, _ = tiny_pairs
    base = ["train", "--config", str(tiny), "--data", str(train), "--quiet", "--set", "train.num_threads=1",
            "--set", "model.rotary=true"]
    assert CliRunner().invoke(app, base + ["--out", str(tmp_path / "plain"), "--max-steps", "2"]).exit_code == 0
    start = load_sam(tmp_path / "plain" / "model.safetensors")[0].state_dict()
    shaped = base + ["--set", f"train.init_weights={tmp_path / 'plain' / 'model.safetensors'}",
                     "--set", "model.scale_ori=true", "--set", "train.lr=0.0"]
    r = CliRunner().invoke(app, shaped + ["--out", str(tmp_path / "so"), "--max-steps", "2",
                                          "--set", "train.lr_scaling=[[1.0e+6, [scale_ori]]]"])
    assert r.exit_code == 0, r.output
    got = load_sam(tmp_path / "so" / "model.safetensors")[0].state_dict()
    new = [k for k in got if ".scale_ori." in k]
    assert sorted(new) == ["posenc.scale_ori.weight", "rotary.scale_ori.weight"]
    # lr 0 x 1e6 is still 0: nothing moves, and the plain weights are there unchanged
    assert all(torch.equal(got[k], start[k]) for k in start if "running" not in k and "num_batches" not in k)
    assert all(not got[k].any() for k in new)
    r = CliRunner().invoke(app, shaped[:-2] + ["--set", "train.lr=1e-3", "--out", str(tmp_path / "so2"),
                                                "--max-steps", "2", "--set", "train.lr_scaling=[[10, [scale_ori]]]"])
    assert r.exit_code == 0, r.output
    got = load_sam(tmp_path / "so2" / "model.safetensors")[0].state_dict()
    assert all(got[k].any() for k in new)
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "bad"), "--max-steps", "1",
                                        "--set", "train.lr_scaling=[[10, [no_such_weights]]]"])
    assert r.exit_code == 1 and "lr_scaling" in r.output and "Traceback" not in r.output


def test_old_pair_files_are_completed_by_drawing_their_pairs_again(photo_dir, tmp_path):
    """add_scale_ori on a file without scales (as written before): the same scales and orientations that a fresh
    `prepare` stores; a pair that does not draw again as stored is refused, and nothing is written."""
    import shutil

    from sam.data.prepare import SHAPE_KEYS, add_scale_ori, prepare_homography

    prepare_homography([photo_dir], tmp_path / "new.h5", 6, num_keypoints=64, seed=3, min_texture=10)
    shutil.copyfile(tmp_path / "new.h5", tmp_path / "old.h5")
    with h5py.File(tmp_path / "old.h5", "r+") as f:
        for g in f["pairs"].values():
            for k in SHAPE_KEYS:
                del g[k]
    assert add_scale_ori(tmp_path / "old.h5", tmp_path / "done.h5", max_pairs=4) == {"pairs": 4}
    with h5py.File(tmp_path / "new.h5") as new, h5py.File(tmp_path / "done.h5") as done:
        assert sorted(done["pairs"]) == sorted(new["pairs"])[:4]
        for key, g in done["pairs"].items():
            for k in new["pairs"][key]:
                assert np.array_equal(g[k][()], new["pairs"][key][k][()]), (key, k)
    with h5py.File(tmp_path / "old.h5", "r+") as f:
        g = f["pairs"][sorted(f["pairs"])[1]]
        g["keypoints0"][0] = g["keypoints0"][0] + 1
    with pytest.raises(ValueError, match="does not draw again as stored"):
        add_scale_ori(tmp_path / "old.h5", tmp_path / "bad.h5")
    assert not (tmp_path / "bad.h5").exists() and not list(tmp_path.glob(".bad.h5*"))
    with pytest.raises(FileExistsError):
        add_scale_ori(tmp_path / "old.h5", tmp_path / "done.h5")


def test_match_pairs_with_scale_ori_weights_on_old_features_is_one_error_line(tmp_path):
    """A features.h5 written before SIFT sizes were stored, matched with model.scale_ori weights: exit 1, one line."""
    from typer.testing import CliRunner

    from sam.io.weights import save_weights
    from samcli.main import app

    save_weights(SAM({**SMALL, "scale_ori": True}), tmp_path / "so.safetensors", {"features": "rootsift"})
    sift = build_extractor("rootsift", 64)
    with h5py.File(tmp_path / "features.h5", "w") as h:
        for i in (0, 1):
            img = textured_photo(10 + i, (320, 240))
            cv2.imwrite(str(tmp_path / f"{i}.png"), img)
            f = sift.extract(img)
            g = h.create_group(f"{i}.png")
            for k, v in hloc.features_to_datasets(Features(f.keypoints, f.scores, f.descriptors, f.image_size)).items():
                g.create_dataset(k, data=v)
    (tmp_path / "pairs.txt").write_text("0.png 1.png\n")
    r = CliRunner().invoke(app, ["match-pairs", str(tmp_path / "pairs.txt"), "--image-dir", str(tmp_path), "--features",
                                 str(tmp_path / "features.h5"), "--matches", str(tmp_path / "matches.h5"), "--weights",
                                 str(tmp_path / "so.safetensors"), "--max-keypoints", "64"])
    assert r.exit_code == 1, r.output
    assert "scales and orientations" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
