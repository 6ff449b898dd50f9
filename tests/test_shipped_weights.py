"""Regression tests of the shipped SAM-RootSIFT model (sam/weights/sam_sift.safetensors, the no-learned-extractor
option) on a real viewpoint pair it never saw (opencv's graf1 -> graf3)."""
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sam.eval.baselines import build_matcher
from sam.eval.pair import evaluate_image_pair
from sam.features import build_extractor
from sam.io.weights import SIFT_WEIGHTS
from sam.model import load_sam
from samcli.main import app

ASSETS = Path(__file__).resolve().parents[1] / "assets"
pytestmark = pytest.mark.skipif(not SIFT_WEIGHTS.is_file(), reason="sam/weights/sam_sift.safetensors not present")


def test_shipped_weights_load_with_their_config():
    model, meta = load_sam(SIFT_WEIGHTS)
    assert model.conf["input_dim"] == 128 and not model.training
    assert meta["features"] == "rootsift"


@pytest.mark.parametrize("order", ["graf1->graf3", "graf3->graf1"])
def test_graf_against_the_nn_baselines(order, graf_h3to1):
    """The shipped model (r7: r6 trained on with SIFT's sizes and orientations) on the same 1024 RootSIFT keypoints as
    the baselines, in either image order: more correct matches than NN+mutual+ratio(0.8) (measured 292 of 406 against
    205 / 212), more precise than NN+mutual (71.9 against 50.4 %), and a usable homography. (The issue's goal also asks
    precision >= 80 %, which it does not reach yet: see README, Results.) r6 before it gave 295 correct of 418, r5 295
    of 424, r4 293 of 431, r3 295 of 428, r2 252 of 387."""
    images, H = (ASSETS / "graf1.png", ASSETS / "graf3.png"), ASSETS / "H1to3p.xml"
    if order == "graf3->graf1":
        images, H = images[::-1], graf_h3to1
    extractor = build_extractor("rootsift", 1024)
    # The homography from the estimator users get (MAGSAC++, `samcli match`). Its corner error is a property of one
    # robust fit, not of the model: on r7's same 404 graf3 -> graf1 matches MAGSAC++ gives 15.7 px and OpenCV's RANSAC
    # 2.5 px in fp32 (Intel Xeon and AMD EPYC alike), bf16 machines gave < 10; the ratio test's matches 3.7 / 13.5 px.
    # So the bound is what every machine and estimator meets with a working model (a broken one is off by hundreds),
    # and the model's own standing is in its correct matches and precision, which do not swing.
    rows = {name: evaluate_image_pair(*images, H, build_matcher(name, SIFT_WEIGHTS if name == "sam" else None), extractor,
                                      ransac="magsac++")
            for name in ("sam", "nn-mutual", "nn-ratio")}
    sam = rows["sam"]
    assert sam["correct"] > rows["nn-ratio"]["correct"], rows
    assert sam["precision"] > rows["nn-mutual"]["precision"] + 5, rows
    assert sam["corner_error"] < 20.0, rows  # a usable homography: under 2 % of graf's 1,024 px diagonal


def test_match_command_on_the_example_pair(tmp_path):
    r = CliRunner().invoke(app, ["match", str(ASSETS / "graf1.png"), str(ASSETS / "graf3.png"), "--weights", str(SIFT_WEIGHTS),
                                 "--out", str(tmp_path / "vis.png"), "--save", str(tmp_path / "m.npz")])
    assert r.exit_code == 0, r.output
    m = np.load(tmp_path / "m.npz")
    assert len(m["matches"]) > 50 and m["inliers"].mean() > 0.5
    assert (tmp_path / "vis.png").stat().st_size > 10_000


def test_auto_dtype_keeps_the_fp32_matches_on_graf():
    """inference_dtype auto (bf16 autocast where the CPU has AMX/AVX512-BF16, else fp32) keeps >= 99 % of
    the fp32 reference's matches, and --dtype float32 is the reference. A match is the two image positions it joins:
    SIFT puts several keypoints at one position (one per dominant orientation: 416 of graf1's 1024), whose near-equal
    assignment rows bf16 rounding may swap (r6: 99.0 % of the fp32 matches keep their keypoint indices and 99.5 %
    their positions; r5 98.1 and 99.5 %, r4 99.3 and 99.8 %). Measured in the CPU's bf16 only where it has AMX/AVX512-BF16 (else both fp32)."""
    from sam.matching import Matcher

    images = ASSETS / "graf1.png", ASSETS / "graf3.png"
    ref = Matcher(SIFT_WEIGHTS, max_keypoints=1024, dtype="float32").match(*images)
    auto = Matcher(SIFT_WEIGHTS, max_keypoints=1024).match(*images)
    assert np.array_equal(ref.keypoints0, auto.keypoints0) and np.array_equal(ref.keypoints1, auto.keypoints1)

    def joined(result):  # [K, 4]: (x0, y0, x1, y1) of every match
        i = np.nonzero(result.matches0 >= 0)[0]
        return np.concatenate([result.keypoints0[i], result.keypoints1[result.matches0[i]]], 1)

    p, q = joined(ref), joined(auto)
    same_positions = np.abs(p[:, None] - q[None]).max(-1) < 0.5  # [K_ref, K_auto]
    kept = same_positions.any(1).mean()
    assert kept >= 0.99, kept
    # and adds few: ties broken the other way can pass the mutual check (r6: 2 new of 418; r5 7 of 419)
    assert (~same_positions.any(0)).sum() <= 0.02 * len(p), (len(p), len(q))
