"""sam.pairs and `samcli pairs`: the image list, exhaustive / sequential / retrieval pairs (VLAD of RootSIFT),
loop closures, the hloc pairs file, bad input."""
import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import textured_photo
from sam.io import hloc
from sam.pairs import (exhaustive_pairs, global_descriptors, list_image_names, make_pairs, retrieval_index_pairs,
                       sequential_index_pairs, vlad)
from samcli.main import app


def view(img: np.ndarray, k: int) -> np.ndarray:
    """A second view of a 'place': rotated a little, zoomed, cropped (what retrieval must see through)."""
    h, w = img.shape
    M = cv2.getRotationMatrix2D((w / 2, h / 2), 8.0 * (k + 1), 1.1)
    return cv2.warpAffine(img, M, (w, h), borderMode=cv2.BORDER_REFLECT)[40:-40, 50:-50]


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    """Four places, two views each: a/p0_0.png ... (one place in a subfolder), plus a text file to ignore."""
    root = tmp_path_factory.mktemp("places")
    (root / "sub").mkdir()
    for p in range(4):
        img = textured_photo(10 + p, size=(480, 360))
        folder = root / "sub" if p == 3 else root
        cv2.imwrite(str(folder / f"p{p}_0.png"), img)
        cv2.imwrite(str(folder / f"p{p}_1.jpg"), view(img, p))
    (root / "notes.txt").write_text("not an image")
    return root


def test_image_list(places, tmp_path):
    names = list_image_names(places)
    assert names == sorted(names) and len(names) == 8
    assert "sub/p3_0.png" in names and "notes.txt" not in names
    with pytest.raises(FileNotFoundError, match="image folder not found"):
        list_image_names(tmp_path / "absent")
    (tmp_path / "file.png").write_bytes(b"x")
    with pytest.raises(NotADirectoryError, match="not a folder"):
        list_image_names(tmp_path / "file.png")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no images found"):
        list_image_names(tmp_path / "empty")
    (tmp_path / "spaced").mkdir()
    (tmp_path / "spaced" / "a b.png").write_bytes(b"x")
    with pytest.raises(ValueError, match="white space"):
        list_image_names(tmp_path / "spaced")


def test_exhaustive_and_sequential():
    names = [f"f{i}.png" for i in range(6)]
    pairs = exhaustive_pairs(names)
    assert len(pairs) == 15 and len(set(pairs)) == 15 and all(a < b for a, b in pairs)
    assert sequential_index_pairs(6, 2) == {(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4), (3, 5), (4, 5)}
    assert sequential_index_pairs(3, 10) == {(0, 1), (0, 2), (1, 2)}
    with pytest.raises(ValueError, match="--window"):
        sequential_index_pairs(6, 0)


def test_retrieval_rule():
    """Top-K by cosine similarity, symmetric pairs once, ties to the lower index, exclusion window."""
    d = np.array([[1, 0, 0], [0.9, 0.1, 0], [0, 1, 0], [0, 0.95, 0.05], [0, 0, 1]], np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert retrieval_index_pairs(d, 1) == {(0, 1), (2, 3), (3, 4)}  # 4's nearest is 3; (0,1) found from both sides
    assert retrieval_index_pairs(d, 1, queries=[0], exclude_within=1) == {(0, 2)}  # 1 inside the window; tie -> 2
    with pytest.raises(ValueError, match="--num-matched"):
        retrieval_index_pairs(d, 0)


def test_vlad():
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((4, 8)).astype(np.float32)
    v = vlad(rng.standard_normal((50, 8)).astype(np.float32), centres)
    assert v.shape == (32,) and abs(np.linalg.norm(v) - 1) < 1e-5
    assert not vlad(np.zeros((0, 8), np.float32), centres).any()


def test_retrieval_finds_the_other_view(places):
    names = list_image_names(places)
    desc = global_descriptors(places, names)
    np.testing.assert_array_equal(desc, global_descriptors(places, names))  # deterministic (seeded k-means)
    assert desc.shape == (8, 32 * 128)
    _, pairs = make_pairs(places, "retrieval", num_matched=1, names=names)
    place = lambda n: n.split("/")[-1][:2]  # noqa: E731
    assert all(place(a) == place(b) for a, b in pairs) and len(pairs) == 4, pairs
    _, pairs3 = make_pairs(places, "retrieval", num_matched=3, names=names)
    assert set(pairs) <= set(pairs3) and len(set(pairs3)) == len(pairs3)
    for n in names:  # every image has at least K partners (more when others chose it)
        assert sum(n in p for p in pairs3) >= 3


def test_sequential_loop_closure(tmp_path):
    """A walk that returns to its start: frame 0 and the last frame show the same place; with a window of 1 only
    the loop closure (every 3rd frame, retrieval outside its window) links them."""
    for i in range(7):
        img = textured_photo(20 + i, size=(480, 360)) if i < 6 else view(textured_photo(20, size=(480, 360)), 1)
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), img)
    _, plain = make_pairs(tmp_path, "sequential", window=1)
    assert plain == [(f"frame_{i:03d}.png", f"frame_{i + 1:03d}.png") for i in range(6)]
    _, closed = make_pairs(tmp_path, "sequential", window=1, loop_closures=3, num_matched=1)
    assert set(plain) < set(closed) and ("frame_000.png", "frame_006.png") in closed
    assert len(closed) == 6 + 2  # frames 0, 3, 6 each add one pair outside their window; 6's is 0's again


def test_cli_writes_hloc_pairs(places, tmp_path):
    out = tmp_path / "deep" / "pairs.txt"
    r = CliRunner().invoke(app, ["pairs", str(places), str(out), "--mode", "exhaustive"])
    assert r.exit_code == 0, r.output
    assert "8 images, 28 exhaustive pairs" in r.stdout
    pairs = hloc.read_pairs(out)
    assert len(pairs) == 28 and ("p0_0.png", "sub/p3_0.png") in pairs
    assert out.read_text().splitlines()[0] == "p0_0.png p0_1.jpg"
    r = CliRunner().invoke(app, ["pairs", str(places), str(out), "--mode", "sequential", "--window", "3"])
    assert r.exit_code == 0 and len(hloc.read_pairs(out)) == 5 * 3 + 2 + 1


@pytest.mark.parametrize("args, message", [
    (["--mode", "nearby"], "unknown pairs mode 'nearby'"),
    (["--mode", "sequential", "--window", "0"], "--window must be at least 1"),
    (["--mode", "retrieval", "--num-matched", "0"], "--num-matched must be at least 1"),
    (["--loop-closures", "-1"], "--loop-closures"),
])
def test_cli_bad_options(places, tmp_path, args, message):
    r = CliRunner().invoke(app, ["pairs", str(places), str(tmp_path / "p.txt"), *args])
    assert r.exit_code == 1 and message in r.stderr and "Traceback" not in r.output
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "p.txt").exists()


def test_cli_bad_folders(tmp_path):
    (tmp_path / "empty").mkdir()
    for folder, message in ((tmp_path / "none", "image folder not found"), (tmp_path / "empty", "no images found")):
        r = CliRunner().invoke(app, ["pairs", str(folder), str(tmp_path / "p.txt")])
        assert r.exit_code == 1 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1
