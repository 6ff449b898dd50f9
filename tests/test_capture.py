"""Capture pairs (sam.data.capture, `samcli prepare capture-pairs`) and their evaluation through the match-pairs
pipeline (sam.eval.image_pairs, `samcli eval image-pairs`): the written H maps image 0 onto image 1, a seed gives
the same files, the photometric changes and the JPEG quality are applied, a perfect matcher scores F1 ~ 100 and
corner error ~ 0 and a shuffled one scores low, stored predictions are rescored without running, bad input is one
line. Procedural photos (conftest.textured_photo) and 320x240 images only."""
from __future__ import annotations

import json
import shutil

import cv2
import h5py
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from conftest import textured_photo
from eval_fixtures import tiny_weights
from sam.data import capture
from sam.eval import image_pairs
from sam.eval.baselines import EvalMatcher
from sam.eval.bootstrap import paired_bootstrap
from sam.matching import Matcher
from samcli import eval_compare, eval_image_pairs, prepare

SMALL = ((320, 240),)
K = 256


def cli_app() -> typer.Typer:
    """`prepare`, `eval image-pairs` and `eval compare` as samcli registers them (samcli/main.py: eval_app.command)."""
    app = typer.Typer()
    app.add_typer(prepare.app, name="prepare")
    ev = typer.Typer()
    ev.command("image-pairs")(eval_image_pairs.image_pairs)
    ev.command("compare")(eval_compare.compare)
    app.add_typer(ev, name="eval")
    return app


def invoke(*args):
    return CliRunner().invoke(cli_app(), [str(a) for a in args])


def one_line_error(r, message: str):
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and message in r.stderr, r.output
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def color_photo(seed: int, size=(800, 600)) -> np.ndarray:
    g = textured_photo(seed, size)
    tint = lambda a, b: np.clip(g * a + b, 0, 255).astype(np.uint8)  # noqa: E731 (gray keeps the texture's contrast)
    return cv2.merge([g, tint(0.9, 10), tint(0.7, 40)])


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """Three photos, a byte copy of one (used once) and a thumbnail (too small for a camera view)."""
    root = tmp_path_factory.mktemp("capture_photos")
    for i in range(3):
        cv2.imwrite(str(root / f"photo{i}.png"), color_photo(i))
    shutil.copyfile(root / "photo0.png", root / "photo0_copy.png")
    cv2.imwrite(str(root / "thumb.png"), color_photo(9, (200, 150)))
    return root


@pytest.fixture(scope="module")
def geo_set(photos, tmp_path_factory):
    """Hard geometry, no photometric change, JPEG at quality 100: image 1 should be image 0 warped by H."""
    out = tmp_path_factory.mktemp("geo") / "set"
    cfg = capture.capture_config("hard", sizes=SMALL, photometric=False, jpeg_quality=(100, 100))
    report = capture.write_capture_set([photos], out, 8, seed=3, cfg=cfg)
    return out, report


@pytest.fixture(scope="module")
def hard_set(photos, tmp_path_factory):
    out = tmp_path_factory.mktemp("hard") / "set"
    r = invoke("prepare", "capture-pairs", "--images", photos, "--out", out, "--num-pairs", 6, "--seed", 5)
    assert r.exit_code == 0, r.output
    return out


def test_camera_homography():
    size = (320, 240)
    assert np.allclose(capture.camera_homography(size), np.eye(3))
    c = np.array([[160.0, 120.0], [170.0, 120.0]])
    from sam.geometry import warp_points

    rolled = warp_points(c, capture.camera_homography(size, roll=90))  # in-plane rotation about the centre
    assert np.allclose(rolled, [[160, 120], [160, 130]], atol=1e-9)
    zoomed = warp_points(c, capture.camera_homography(size, zoom=2.0, shift=(0.1, 0.0)))
    assert np.allclose(zoomed, [[192, 120], [212, 120]], atol=1e-9)
    tilted = capture.camera_homography(size, pitch=20, yaw=-15)
    assert abs(tilted[2, 0]) > 1e-4 and abs(tilted[2, 1]) > 1e-4  # out-of-plane tilt: a true perspective


def test_set_layout(geo_set, photos):
    out, report = geo_set
    pairs = [line.split() for line in (out / "pairs.txt").read_text().splitlines()]
    assert len(pairs) == 8 and all(len(p) == 2 for p in pairs)
    settings = json.loads((out / "capture.json").read_text())
    assert settings["seed"] == 3 and settings["strength"] == "hard" and settings["config"]["sizes"] == [[320, 240]]
    # the copy and the thumbnail are left out
    assert sorted(settings["photos"]) == sorted(str(photos / f"photo{i}.png") for i in range(3))
    assert report["duplicates"] == [str(photos / "photo0_copy.png")] and report["too_small"] == [str(photos / "thumb.png")]
    Hs = capture.read_homographies(out / "homographies.h5", pairs)
    for (n0, n1), H in Hs.items():
        for n in (n0, n1):
            assert cv2.imread(str(out / "images" / n)).shape == (240, 320, 3)
        assert H.shape == (3, 3) and not np.allclose(H, np.eye(3))
    motions = [p["motion"] for p in settings["pairs"]]
    assert all(abs(m["roll"]) <= 45 and abs(m["pitch"]) <= 30 and 0.5 <= m["zoom"] <= 2.0 for m in motions)


def test_h_maps_image0_onto_image1(geo_set):
    """Warping image 0 by the written H reproduces image 1 where both see the photo; 4 px off it does not."""
    out, _ = geo_set
    settings = json.loads((out / "capture.json").read_text())
    Hs = capture.read_homographies(out / "homographies.h5", [(p["name0"], p["name1"]) for p in settings["pairs"]])
    shift = np.array([[1, 0, 4.0], [0, 1, 0], [0, 0, 1]])
    for p in settings["pairs"]:
        img0, img1 = (cv2.imread(str(out / "images" / p[k]), cv2.IMREAD_GRAYSCALE).astype(np.float32) for k in ("name0", "name1"))
        photo = capture.load_photo(p["photo"])
        ones = np.full(photo.shape[:2], 255, np.uint8)
        mask0, mask1 = (cv2.warpPerspective(ones, np.asarray(p[k]), (320, 240), flags=cv2.INTER_NEAREST) > 0
                        for k in ("H_src0", "H_src1"))
        H = Hs[(p["name0"], p["name1"])]
        valid = (cv2.warpPerspective(mask0.astype(np.uint8), H, (320, 240), flags=cv2.INTER_NEAREST) > 0) & mask1
        valid = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        assert valid.mean() > 0.1, p
        blur = lambda x: cv2.GaussianBlur(x, (0, 0), 1.5)  # noqa: E731 (the views sample the photo at different scales)
        err = np.abs(blur(cv2.warpPerspective(img0, H, (320, 240))) - blur(img1))[valid].mean()
        err_off = np.abs(blur(cv2.warpPerspective(img0, shift @ H, (320, 240))) - blur(img1))[valid].mean()
        assert err < 4.0 and err < 0.4 * err_off, (p["name0"], err, err_off)


def test_same_seed_same_files(geo_set, photos, tmp_path):
    out, _ = geo_set
    cfg = capture.capture_config("hard", sizes=SMALL, photometric=False, jpeg_quality=(100, 100))
    capture.write_capture_set([photos], tmp_path / "again", 8, seed=3, cfg=cfg)
    for name in ("pairs.txt", "capture.json", *(f"images/{p.name}" for p in (out / "images").iterdir())):
        assert (tmp_path / "again" / name).read_bytes() == (out / name).read_bytes(), name
    capture.write_capture_set([photos], tmp_path / "other", 8, seed=4, cfg=cfg)
    pairs = [tuple(line.split()) for line in (out / "pairs.txt").read_text().splitlines()]
    a = capture.read_homographies(out / "homographies.h5", pairs)
    b = capture.read_homographies(tmp_path / "again" / "homographies.h5", pairs)
    c = capture.read_homographies(tmp_path / "other" / "homographies.h5", pairs)
    assert all(np.array_equal(a[p], b[p]) for p in pairs) and not any(np.allclose(a[p], c[p]) for p in pairs)


def jpeg_luma_quant0(data: bytes) -> int:
    """The first (DC) entry of a baseline JPEG's first quantisation table (DQT marker FFDB)."""
    i = data.index(b"\xff\xdb")
    assert data[i + 4] >> 4 == 0  # 8-bit table
    return data[i + 5]


def libjpeg_quant0(quality: int) -> int:
    """libjpeg's DC luminance quantiser at `quality` (the standard table's 16, scaled by jpeg_quality_scaling)."""
    scale = 5000 // quality if quality < 50 else 200 - 2 * quality
    return min(255, max(1, (16 * scale + 50) // 100))


def test_photometric_changes_applied(hard_set):
    settings = json.loads((hard_set / "capture.json").read_text())
    qualities = []
    for p in settings["pairs"]:
        p0, p1 = p["photometric"]
        assert p0["noise_seed"] != p1["noise_seed"] and p0["ev"] != p1["ev"]  # both images, independently
        for name, ph in ((p["name0"], p0), (p["name1"], p1)):
            q = ph["jpeg_quality"]
            assert 40 <= q <= 95
            assert jpeg_luma_quant0((hard_set / "images" / name).read_bytes()) == libjpeg_quant0(q)
            qualities.append(q)
    assert len(set(qualities)) > 3
    assert max(abs(p["photometric"][0]["ev"]) for p in settings["pairs"]) > 0.3


def test_degrade_image_statistics():
    img = textured_photo(1, (320, 240))
    neutral = capture.sample_photometric(capture.capture_config("hard", photometric=False), np.random.default_rng(0))
    assert np.abs(capture.degrade_image(img, neutral).astype(int) - img).max() <= 1
    base = dict(neutral)
    brighter = capture.degrade_image(img, {**base, "ev": 1.0})
    darker = capture.degrade_image(img, {**base, "ev": -1.0})
    assert brighter.mean() > img.mean() + 15 and darker.mean() < img.mean() - 15
    assert capture.degrade_image(img, {**base, "gamma": 1.4}).mean() < img.mean() - 10
    lap = lambda x: cv2.Laplacian(x.astype(np.float32), cv2.CV_32F).var()  # noqa: E731
    assert lap(capture.degrade_image(img, {**base, "defocus_sigma": 2.0})) < 0.3 * lap(img)
    assert lap(capture.degrade_image(img, {**base, "motion_length": 9.0, "motion_angle": 30.0})) < 0.5 * lap(img)
    flat = np.full((120, 160), 128, np.uint8)
    assert capture.degrade_image(flat, {**base, "read_noise": 0.01, "shot_noise": 0.004}).std() > 2.0
    noisy = {**base, "read_noise": 0.01}
    assert np.array_equal(capture.degrade_image(img, noisy), capture.degrade_image(img, noisy))  # seeded
    sizes = [len(capture.encode_jpeg(img, q)) for q in (40, 70, 95)]
    assert sizes[0] < sizes[1] < sizes[2]


# ---------------------------------------------------------------- evaluation
@pytest.fixture(scope="module")
def exact_set(tmp_path_factory):
    """Two pairs with exact ground truth: an image and its copy (H = I), a crop and the crop 12 px right and 7 px
    down of it (H a translation). PNG, so both images of a pair hold the same pixels."""
    root = tmp_path_factory.mktemp("exact")
    (root / "images").mkdir()
    photo = color_photo(4, (700, 500))
    a = photo[100:340, 100:420]
    cv2.imwrite(str(root / "images" / "a.png"), a)
    cv2.imwrite(str(root / "images" / "a_copy.png"), a)
    cv2.imwrite(str(root / "images" / "b.png"), photo[200:440, 300:620])
    cv2.imwrite(str(root / "images" / "b_moved.png"), photo[207:447, 312:632])
    (root / "pairs.txt").write_text("a.png a_copy.png\nb.png b_moved.png\n")
    T = np.array([[1, 0, -12.0], [0, 1, -7.0], [0, 0, 1]])
    capture.write_homographies(root / "homographies.h5", {("a.png", "a_copy.png"): np.eye(3), ("b.png", "b_moved.png"): T})
    return root


def run_eval(data, out, *extra):
    return invoke("eval", "image-pairs", "--data", data, "--out", out, "--max-keypoints", K, "--device", "cpu", *extra)


def test_perfect_matcher_scores_one_and_is_rescored(exact_set, tmp_path):
    out = tmp_path / "nn.json"
    r = run_eval(exact_set, out, "--matcher", "nn-mutual", "--features", "rootsift")
    assert r.exit_code == 0, r.output
    rep = json.loads(out.read_text())
    s = rep["summary"]
    assert rep["kind"] == "homography" and rep["evaluation"] == "image-pairs" and s["pairs"] == 2
    assert s["f1"] > 99 and s["precision"] > 99 and s["auc@1px"] > 90 and s["matches_per_pair"] > 50
    assert all(p["corner_error"] < 0.5 and p["n_gt"] > 50 for p in rep["per_pair"])  # SIFT: sub-pixel shifts of coarse octaves
    assert rep["matcher_info"]["extractor"] == "rootsift" and rep["matcher_info"]["max_keypoints"] == K
    assert (tmp_path / "nn.features.h5").is_file() and (tmp_path / "nn.matches.h5").is_file()
    # stored predictions of the same settings: scored again, nothing extracted or matched
    r = run_eval(exact_set, out, "--matcher", "nn-mutual", "--features", "rootsift")
    assert r.exit_code == 0, r.output
    again = json.loads(out.read_text())
    assert again["match_pairs"]["extracted"] == 0 and again["match_pairs"]["matched"] == 0
    assert again["predictions_reused"] == 2 and again["per_pair"] == rep["per_pair"]
    # other settings into the same files: refused
    r = invoke("eval", "image-pairs", "--data", exact_set, "--out", out, "--max-keypoints", 128, "--matcher",
               "nn-mutual", "--features", "rootsift")
    one_line_error(r, "of another run")


def test_reversed_order_reuses_features_and_inverts_h(exact_set, hard_set, tmp_path):
    """--reversed matches each pair with its images exchanged against the inverted homography: a perfect matcher
    still scores ~100 on the translated pair (a homography left as it was puts the truth 28 px away), the forward
    run's features are reused, and each order's matches file is refused to the other order."""
    nn = ("--matcher", "nn-mutual", "--features", "rootsift")
    fwd, rev = tmp_path / "fwd.json", tmp_path / "rev.json"
    assert run_eval(exact_set, fwd, *nn).exit_code == 0
    r = run_eval(exact_set, rev, *nn, "--reversed", "--features-h5", tmp_path / "fwd.features.h5")
    assert r.exit_code == 0, r.output
    assert "images exchanged" in r.output
    f, b = json.loads(fwd.read_text()), json.loads(rev.read_text())
    assert f["pair_order"] == "forward" and b["pair_order"] == "reversed"
    assert b["match_pairs"]["extracted"] == 0 and b["match_pairs"]["matched"] == 2
    assert [p["pair"] for p in b["per_pair"]] == ["a_copy.png a.png", "b_moved.png b.png"]
    assert b["summary"]["f1"] > 99 and all(p["corner_error"] < 0.5 for p in b["per_pair"])
    # a mutual nearest-neighbour matcher is symmetric: the same matches in either order (but for ties of
    # near-identical SIFT descriptors at one point)
    for pf, pb in zip(f["per_pair"], b["per_pair"]):
        assert abs(pf["n_pred"] - pb["n_pred"]) <= 0.02 * pf["n_pred"]
    with h5py.File(tmp_path / "rev.matches.h5") as h:
        assert h.attrs["sam_pair_order"] == "reversed" and set(h) == {"a_copy.png", "b_moved.png"}
    one_line_error(run_eval(exact_set, rev, *nn, "--features-h5", tmp_path / "fwd.features.h5",
                            "--predictions", tmp_path / "rev.matches.h5"), "pair_order=reversed; this run: pair_order=forward")
    one_line_error(run_eval(exact_set, rev, *nn, "--reversed", "--features-h5", tmp_path / "fwd.features.h5",
                            "--predictions", tmp_path / "fwd.matches.h5"), "pair_order=forward; this run: pair_order=reversed")
    # on warped pairs the reversed order scores what the forward one does, up to the borders the two orders see
    ours = {}
    for order in ((), ("--reversed",)):
        out = tmp_path / f"hard{len(order)}.json"
        assert run_eval(hard_set, out, "--matcher", "nn-ratio", *order,
                        "--features-h5", tmp_path / "hard.features.h5").exit_code == 0
        ours[order] = json.loads(out.read_text())["summary"]
    assert abs(ours[()]["f1"] - ours[("--reversed",)]["f1"]) < 10 and ours[("--reversed",)]["f1"] > 20


def test_shuffled_matcher_scores_low(exact_set, tmp_path):
    m = Matcher(None, K, None, "rootsift", "cpu", matcher="nn-mutual")
    honest = m.peer

    def shuffled(data):
        out = honest(data)
        m0 = out["matches0"].clone()
        valid = m0 >= 0
        m0[valid] = m0[valid].roll(7)
        return {"matches0": m0, "matching_scores0": out["matching_scores0"]}

    m.peer = EvalMatcher("nn-mutual", shuffled, honest.input_dim, None, {"shuffled": True})
    rep, _ = image_pairs.evaluate_image_pairs(exact_set, m, tmp_path / "f.h5", tmp_path / "m.h5")
    assert rep["summary"]["f1"] < 10 and rep["summary"]["auc@10px"] < 10
    assert all(p["n_pred"] > 50 for p in rep["per_pair"])


def test_sam_through_match_pairs(exact_set, hard_set, tmp_path):
    """SAM (a tiny model at nearest-neighbour init) through the pipeline; the reports are `eval compare` input."""
    w = tiny_weights(tmp_path / "w.safetensors", noise=0.02, nn_init=True, alpha_init=1000)
    r = run_eval(exact_set, tmp_path / "sam.json", "--weights", w, "--dtype", "float32")
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "sam.json").read_text())
    assert rep["matcher"] == "sam" and rep["matcher_info"]["weights"] == str(w) and rep["summary"]["f1"] > 90
    for name, extra in (("sam_hard", ("--weights", w, "--dtype", "float32")), ("nn_hard", ("--matcher", "nn-ratio"))):
        r = run_eval(hard_set, tmp_path / f"{name}.json", *extra)
        assert r.exit_code == 0, r.output
        rows = json.loads((tmp_path / f"{name}.json").read_text())["per_pair"]
        assert len(rows) == 6 and all({"pair", "n_pred", "n_correct", "n_gt", "n_found", "corner_error"} <= set(p) for p in rows)
    diff = paired_bootstrap(str(tmp_path / "sam_hard.json"), [str(tmp_path / "nn_hard.json")], draws=50)
    assert diff["base"]["pairs"] == 6


def test_theta_sweep_equals_runs_at_each_theta(hard_set, tmp_path):
    """--thetas scores the stored matches at higher match thresholds: the summaries are those of running the matcher
    at each θ (SAM keeps a mutual match whose score exceeds θ, and the score does not depend on θ)."""
    import h5py

    w = tiny_weights(tmp_path / "w.safetensors", noise=0.02, nn_init=True, alpha_init=1000)
    args = ("--weights", w, "--dtype", "float32")
    r = run_eval(hard_set, tmp_path / "t0.json", *args, "--threshold", "0")
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "t0.matches.h5") as f:  # two θ inside the stored scores, so that both cut
        scores = np.concatenate([g[k]["matching_scores0"][()] for g in f.values() for k in g])
    thetas = [round(float(np.quantile(scores[scores > 0], q)), 3) for q in (0.3, 0.7)]
    r = run_eval(hard_set, tmp_path / "t0.json", *args, "--threshold", "0", "--thetas", ",".join(map(str, thetas)),
                 "--sweep-reports")
    assert r.exit_code == 0, r.output  # the stored matches, scored again at each θ: nothing matched
    report = json.loads((tmp_path / "t0.json").read_text())
    sweep = report["theta_sweep"]
    assert report["match_pairs"]["matched"] == 0 and [row["theta"] for row in sweep] == thetas
    assert f"θ {thetas[1]:g}: P" in r.output
    assert report["summary"]["matches_per_pair"] > sweep[0]["matches_per_pair"] > sweep[1]["matches_per_pair"] > 0
    timing = ("features_ms_per_image", "match_ms_per_pair")
    for row in sweep:
        out = tmp_path / f"t{row['theta']}.json"
        r = run_eval(hard_set, out, *args, "--threshold", str(row["theta"]))
        assert r.exit_code == 0, r.output
        ran = json.loads(out.read_text())
        assert {k: v for k, v in ran["summary"].items() if k not in timing} == {k: v for k, v in row.items() if k != "theta"}
        # --sweep-reports: the whole report of that θ, per pair, as the run's (what eval compare reads)
        swept = json.loads((tmp_path / f"t0.theta{row['theta']:g}.json").read_text())
        assert swept["per_pair"] == ran["per_pair"] and swept["matcher_info"] == ran["matcher_info"]
        assert swept["summary"] == {k: v for k, v in row.items() if k != "theta"} and swept["swept_from_threshold"] == 0
    r = invoke("eval", "compare", tmp_path / f"t{thetas[0]}.json", tmp_path / f"t0.theta{thetas[0]:g}.json")
    assert r.exit_code == 0 and "+0.0" in r.output, r.output
    one_line_error(run_eval(hard_set, tmp_path / "t0.json", *args, "--sweep-reports"), "give --thetas too")
    from sam.eval.image_pairs import read_image_pair_set, score_image_pairs
    from sam.eval.metrics import matches_above
    # score_image_pairs' select: any rule on the stored matches and scores; θ's own rule gives θ's rows
    files = (read_image_pair_set(hard_set), report["features_h5"], report["predictions"])
    assert score_image_pairs(*files, select=lambda m, sc: matches_above(m, sc, thetas[0])) == \
        score_image_pairs(*files, min_score=thetas[0])
    one_line_error(run_eval(hard_set, tmp_path / "low.json", *args, "--threshold", "0.3", "--thetas", "0.2"),
                   "a lower one needs a run at it")
    one_line_error(run_eval(hard_set, tmp_path / "nn.json", "--matcher", "nn-mutual", "--thetas", "0.5"),
                   "needs SAM or LightGlue")
    one_line_error(run_eval(hard_set, tmp_path / "bad.json", *args, "--thetas", "0.3,x"), "joined by commas")
    assert not any((tmp_path / f"{n}.json").exists() for n in ("low", "nn", "bad"))


def test_capture_training_pairs_carry_the_true_homography(geo_set, tmp_path):
    """`prepare capture-training`: each pair's features are the extractor's on its JPEG images (as matched), the ground
    truth is mutual and within the positive radius under the set's H, every view keeps its own size, and the file
    reads as training pairs."""
    from sam.data.pairs import PairDataset, collate, to_model_input
    from sam.data.prepare import pair_file_from_capture
    from sam.features import build_extractor
    from sam.geometry import warp_points
    from sam.io.images import read_image

    out = tmp_path / "train.h5"
    r = invoke("prepare", "capture-training", "--data", geo_set[0], "--out", out, "--features", "rootsift",
               "--num-keypoints", K)
    assert r.exit_code == 0, r.output
    pairs = capture.hloc.read_pairs(geo_set[0] / capture.PAIRS_FILE)
    homographies = capture.read_homographies(geo_set[0] / capture.HOMOGRAPHIES_FILE, pairs)
    photo_of = {(p["name0"], p["name1"]): p["photo"] for p in json.loads((geo_set[0] / capture.SETTINGS_FILE).read_text())["pairs"]}
    extractor = build_extractor("rootsift", K, as_matched=True)
    data = PairDataset(out)
    assert len(data) == len(pairs)
    matched = 0
    with h5py.File(out) as f:
        sources = [f["pairs"][k].attrs["source"] for k in sorted(f["pairs"])]
    for i, (n0, n1) in enumerate(pairs):
        item = data[i]
        assert sources[i] == photo_of[(n0, n1)]
        np.testing.assert_allclose(item["H_0to1"].numpy(), homographies[(n0, n1)])
        for side, name in enumerate((n0, n1)):
            img = read_image(geo_set[0] / capture.IMAGES_DIR / name)
            assert item[f"image_size{side}"].tolist() == [img.shape[1], img.shape[0]]
            feats = extractor.extract(img)
            n = len(feats.keypoints)
            np.testing.assert_array_equal(item[f"keypoints{side}"][:n].numpy(), feats.keypoints)
            assert (item[f"scores{side}"][n:] == 0).all()  # the padding
        gt0, gt1 = item["gt_matches0"].numpy(), item["gt_matches1"].numpy()
        pos = np.flatnonzero(gt0 >= 0)
        assert (gt1[gt0[pos]] == pos).all()
        err = np.linalg.norm(warp_points(item["keypoints0"][pos].numpy(), homographies[(n0, n1)])
                             - item["keypoints1"][gt0[pos]].numpy(), axis=1)
        assert (err < 3.0).all()
        matched += len(pos)
    assert matched > 10 * len(pairs)  # exact geometry, no photometric change: many true matches
    batch = to_model_input(collate([data[0], data[1]]))
    assert batch["image1"]["image_size"].shape == (2, 2)
    with pytest.raises(FileExistsError, match="exists"):
        pair_file_from_capture(geo_set[0], out, K, "rootsift")
    one_line_error(invoke("prepare", "capture-training", "--data", tmp_path, "--out", tmp_path / "o.h5",
                          "--features", "rootsift"), "not a capture set")


# ---------------------------------------------------------------- bad input
def test_prepare_bad_input(tmp_path, photos, geo_set):
    one_line_error(invoke("prepare", "capture-pairs", "--images", tmp_path / "nowhere", "--out", tmp_path / "o"),
                   "image folder not found")
    (tmp_path / "empty").mkdir()
    one_line_error(invoke("prepare", "capture-pairs", "--images", tmp_path / "empty", "--out", tmp_path / "o"),
                   "no images found")
    one_line_error(invoke("prepare", "capture-pairs", "--images", photos, "--out", geo_set[0]), "is not empty")
    one_line_error(invoke("prepare", "capture-pairs", "--images", photos, "--out", tmp_path / "o", "--strength", "wild"),
                   "unknown strength 'wild'")
    assert not (tmp_path / "o").exists()


def test_eval_bad_input(tmp_path, exact_set):
    one_line_error(run_eval(tmp_path / "nowhere", tmp_path / "r.json"), "image-pair set not found")
    (tmp_path / "empty").mkdir()
    one_line_error(run_eval(tmp_path / "empty", tmp_path / "r.json"), "has no pairs.txt")
    broken = tmp_path / "broken"
    shutil.copytree(exact_set, broken)
    (broken / "homographies.h5").write_bytes(b"not an h5 file")
    one_line_error(run_eval(broken, tmp_path / "r.json"), "not a readable HDF5 file")
    with h5py.File(broken / "homographies.h5", "w") as f:
        f["a.png/a_copy.png"] = np.full((3, 3), np.nan)
    one_line_error(run_eval(broken, tmp_path / "r.json"), "is not an invertible 3x3 matrix")
    with h5py.File(broken / "homographies.h5", "w") as f:
        f["a.png/a_copy.png"] = np.eye(3)
    one_line_error(run_eval(broken, tmp_path / "r.json"), "has no homography for pair b.png b_moved.png")
    (broken / "homographies.h5").unlink()
    one_line_error(run_eval(broken, tmp_path / "r.json"), "homographies not found")
    assert not (tmp_path / "r.json").exists()
