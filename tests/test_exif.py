"""EXIF orientation (sam.io.exif): images are decoded upright as Pillow shows them, keypoints map between the upright
and the stored pixels exactly, and match-pairs writes the stored frame that COLMAP reads, so a phone's portrait
photo gives the same matches as the same picture saved upright, and a database whose cameras fit its keypoints."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import PIL.Image
import PIL.ImageOps
import pytest

from eval_fixtures import tiny_weights
from sam.io import exif, hloc
from sam.io.images import decode_image, decode_oriented
from sam.match_pairs import match_pairs

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def save_with_orientation(path: Path, bgr: np.ndarray, orientation: int) -> Path:
    """`bgr` as the stored pixels of a lossless PNG whose EXIF says `orientation`."""
    im = PIL.Image.fromarray(np.ascontiguousarray(bgr[..., ::-1]))
    tags = im.getexif()
    tags[exif.EXIF_ORIENTATION_TAG] = orientation
    im.save(path, exif=tags.tobytes())
    return path


@pytest.mark.parametrize("orientation", exif.ORIENTATIONS)
def test_decoded_upright_as_pillow_shows_it_and_points_follow_their_pixels(tmp_path, orientation):
    h, w = 5, 7
    codes = np.arange(h * w, dtype=np.uint8).reshape(h, w) * 7  # every pixel its own value
    stored = np.stack([codes, 255 - codes, np.full_like(codes, orientation)], -1)
    path = save_with_orientation(tmp_path / "p.png", stored, orientation)
    img, size, found = decode_oriented(path, grayscale=False)
    shown = np.asarray(PIL.ImageOps.exif_transpose(PIL.Image.open(path)))[..., ::-1]
    assert found == orientation and np.array_equal(img, shown)
    assert size == (img.shape[1], img.shape[0]) == exif.upright_size((w, h), orientation)
    assert np.array_equal(decode_image(path, grayscale=False)[0], img)
    ys, xs = np.mgrid[0:h, 0:w]
    points = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    up = exif.to_upright(points, orientation, (w, h)).round().astype(int)
    assert np.array_equal(img[up[:, 1], up[:, 0], 0], codes.ravel())  # each pixel went where its point went
    rng = np.random.default_rng(orientation)
    p = rng.uniform(-0.5, [w - 0.5, h - 0.5], (20, 2))
    assert np.allclose(exif.to_stored(exif.to_upright(p, orientation, (w, h)), orientation, (w, h)), p)
    # an orientation is a direction: it turns as a short step from its point does
    a = rng.uniform(0, 2 * np.pi, 20)
    step = exif.to_upright(p + 1e-3 * np.stack([np.cos(a), np.sin(a)], 1), orientation, (w, h)) - \
        exif.to_upright(p, orientation, (w, h))
    turned = exif.angles_to_upright(a, orientation)
    assert np.allclose(np.stack([np.cos(turned), np.sin(turned)], 1), step / 1e-3, atol=1e-6)
    assert np.allclose(np.exp(1j * exif.angles_to_stored(turned, orientation)), np.exp(1j * a))


def test_unreadable_or_missing_tags_mean_upright(tmp_path):
    plain = tmp_path / "plain.png"
    cv2.imwrite(str(plain), np.zeros((4, 6), np.uint8))
    bogus = tmp_path / "bogus.png"
    (tmp_path / "bogus.png").write_bytes(b"not an image")
    assert exif.read_orientation(plain) == exif.read_orientation(bogus) == 1
    odd = save_with_orientation(tmp_path / "odd.png", np.zeros((4, 6, 3), np.uint8), 9)  # outside 1-8
    assert decode_oriented(odd)[2] == 1 and decode_oriented(odd)[0].shape == (4, 6)


@pytest.fixture(scope="module")
def portrait_run(tmp_path_factory):
    """graf1 stored turned a quarter left with orientation 6 (shown as graf1, as phones store portrait shots),
    beside graf1 itself; both matched to graf3 by match-pairs with SIFT-based weights."""
    root = tmp_path_factory.mktemp("exif")
    images = root / "images"
    images.mkdir()
    graf1 = cv2.imread(str(ASSETS / "graf1.png"))
    cv2.imwrite(str(images / "graf1.png"), graf1)
    cv2.imwrite(str(images / "graf3.png"), cv2.imread(str(ASSETS / "graf3.png")))
    save_with_orientation(images / "portrait.png", cv2.rotate(graf1, cv2.ROTATE_90_COUNTERCLOCKWISE), 6)
    (root / "pairs.txt").write_text("graf1.png graf3.png\nportrait.png graf3.png\n")
    weights = tiny_weights(root / "w.safetensors", nn_init=True, alpha_init=1000)
    match_pairs(root / "pairs.txt", images, root / "features.h5", root / "matches.h5", weights=weights,
                max_keypoints=256, dtype="float32")
    return root


def test_match_pairs_stores_the_files_pixels_and_matches_as_upright(portrait_run):
    with hloc.open_h5(portrait_run / "features.h5") as f:
        upright_file = hloc.read_feature_arrays(f, "graf1.png")
        stored = hloc.read_feature_arrays(f, "portrait.png")
        turned = hloc.read_feature_arrays(f, "portrait.png", upright=True)
        assert int(f["portrait.png/exif_orientation"][()]) == 6 and "exif_orientation" not in f["graf1.png"]
    assert stored["image_size"] == (640, 800) and upright_file["image_size"] == turned["image_size"] == (800, 640)
    assert len(stored["keypoints"]) > 100
    assert stored["keypoints"][:, 0].max() < 640 and stored["keypoints"][:, 1].max() < 800
    # the same pixels were extracted: the same features, in the other frame
    assert np.allclose(turned["keypoints"], upright_file["keypoints"], atol=1e-3)
    assert np.array_equal(turned["descriptors"], upright_file["descriptors"])
    assert np.allclose(np.exp(1j * turned["oris"]), np.exp(1j * upright_file["oris"]), atol=1e-5)
    with hloc.open_h5(portrait_run / "matches.h5") as f:
        m_upright, _ = hloc.read_matches(f, "graf1.png", "graf3.png")
        m_portrait, _ = hloc.read_matches(f, "portrait.png", "graf3.png")
    assert (m_upright >= 0).sum() > 20 and np.array_equal(m_portrait, m_upright)


def test_colmap_database_cameras_fit_the_keypoints(portrait_run, tmp_path):
    pytest.importorskip("pycolmap")
    from sam.reconstruction import build_database

    names = ["graf1.png", "graf3.png", "portrait.png"]
    pairs = [("graf1.png", "graf3.png"), ("portrait.png", "graf3.png")]
    counts = build_database(tmp_path / "db.db", portrait_run / "images", names, pairs,
                            portrait_run / "features.h5", portrait_run / "matches.h5", camera_mode="per-image")
    assert counts["images"] == 3 and counts["matches"] > 40
    # a features file of another tool, in the upright frame, is refused in one line instead of imported
    foreign = tmp_path / "foreign.h5"
    with hloc.open_h5(portrait_run / "features.h5") as f, hloc.open_h5(foreign, "w") as g:
        for n in names:
            arrays = hloc.read_feature_arrays(f, n, upright=True)
            hloc.write_group(g, n, {"keypoints": arrays["keypoints"], "descriptors": arrays["descriptors"].T,
                                    "scores": arrays["scores"], "image_size": np.asarray(arrays["image_size"])})
    with pytest.raises(ValueError, match="portrait.png: COLMAP reads a 640x800 image but foreign.h5 holds keypoints "
                                         "of a 800x640 one"):
        build_database(tmp_path / "db2.db", portrait_run / "images", names, pairs, foreign,
                       portrait_run / "matches.h5", camera_mode="per-image")
