"""The synthetic scene: exact depth and poses in the MegaDepth layout, overlap from identical to disjoint."""
import numpy as np
import pytest
from typer.testing import CliRunner

from sam.data import colmap
from sam.data.depth import read_depth, sample_depth
from sam.data.megadepth import load_scene_info
from sam.data.synthetic_scene import build_planes, default_cameras, make_scene, procedural_texture, render
from samcli.main import app

SIZE = (320, 240)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    # procedural textures: the geometry checks must not depend on which wallpaper packages a machine has
    report = make_scene(out, views=5, seed=0, size=SIZE, textures="procedural")
    return out, report


def test_layout_and_colmap_model(scene):
    out, report = scene
    dense = out / "synthetic" / "dense0"
    assert sorted(p.name for p in (dense / "imgs").iterdir()) == [f"view_{k:03d}.png" for k in range(5)]
    views, points = colmap.read_model(dense / "sparse")
    assert len(views) == 5 and len(points) == report["points3D"]
    info = load_scene_info(out / "scene_info" / "synthetic.npz", out)
    for k, view in enumerate(views):
        np.testing.assert_allclose(view.pose, info.poses[k], atol=1e-9)
        np.testing.assert_allclose(view.K, info.intrinsics[k], atol=1e-9)
        assert info.image_paths[k].endswith(view.name)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    out = tmp_path_factory.mktemp("room")
    report = make_scene(out, views=5, seed=0, size=SIZE, textures="procedural", layout="room")
    return out, report


@pytest.mark.parametrize("which", ["scene", "room"])
def test_observations_reproject_exactly_onto_the_depth_maps(which, request):
    """Every 3D point of the model projects onto its stored 2D observation, and the depth map there is its z
    (in the room too, where each poster is a plane a centimetre in front of its wall)."""
    out, _ = request.getfixturevalue(which)
    dense = out / "synthetic" / "dense0"
    views, points = colmap.read_model(dense / "sparse")
    checked = 0
    for view in views:
        depth = read_depth(dense / "depths" / view.name.replace(".png", ".h5"))
        X = np.stack([points[int(p)] for p in view.point3D_ids]) @ view.pose[:3, :3].T + view.pose[:3, 3]
        uv = X @ view.K.T
        np.testing.assert_allclose(uv[:, :2] / uv[:, 2:], view.xys, atol=2e-3)   # COLMAP pixel convention
        d, valid = sample_depth(depth, view.xys - 0.5)                              # depth maps: OpenCV pixels
        assert valid.mean() > 0.95
        rel = np.abs(d[valid] - X[valid, 2]) / X[valid, 2]
        assert np.median(rel) < 1e-4 and (rel < 0.01).all()
        checked += len(view.xys)
    assert checked > 1000


def test_overlap_spans_high_to_none(scene):
    _, report = scene
    ov = np.minimum(report["overlap"], report["overlap"].T)
    arc = ov[:4, :4][~np.eye(4, dtype=bool)]
    assert arc.max() > 0.5 and arc.min() > 0.05 and arc.min() < 0.4   # high to low along the arc
    assert (ov[4, :4] == 0).all()                                     # the view looking away sees none of it
    assert (np.diag(ov) == 1).all()


def test_identical_views_have_overlap_one_and_disjoint_zero(tmp_path):
    cams = default_cameras(3, (160, 120), np.random.default_rng(1))
    report = make_scene(tmp_path, seed=1, size=(160, 120), textures="procedural", cameras=[cams[0], cams[0], cams[2]])
    ov = report["overlap"]
    assert ov[0, 1] == 1.0 and ov[1, 0] == 1.0
    assert ov[0, 2] == 0.0 and ov[2, 0] == 0.0 and ov[1, 2] == 0.0


def test_rendering_is_deterministic_and_depth_is_positive_where_known():
    rng = np.random.default_rng(3)
    planes = build_planes([procedural_texture(rng, 128) for _ in range(6)], rng)
    view = default_cameras(2, (96, 72), rng)[0]
    img_a, depth_a = render(planes, view)
    img_b, depth_b = render(planes, view)
    assert np.array_equal(img_a, img_b) and np.array_equal(depth_a, depth_b)
    assert depth_a.dtype == np.float32 and (depth_a >= 0).all() and (depth_a > 0).mean() > 0.5
    assert img_a.std() > 10  # textured, not blank


def test_cli(tmp_path):
    runner = CliRunner()
    args = ["prepare", "synthetic-scene", "--out", str(tmp_path), "--views", "3", "--size", "96", "72",
            "--textures", "procedural"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "synthetic" / "pairs_gt.txt").is_file()
    again = runner.invoke(app, args)
    assert again.exit_code == 1 and "exists" in again.output and "Traceback" not in again.output
    bad = runner.invoke(app, ["prepare", "synthetic-scene", "--out", str(tmp_path / "x"), "--textures", str(tmp_path / "none")])
    assert bad.exit_code == 1 and "not found" in bad.output


def test_photometric_scene_keeps_the_geometry_and_degrades_every_view(scene, tmp_path):
    """--photometric: the same cameras, depth maps, 3D points and GT pairs as the clean scene of the same seed;
    the views are JPEGs of the clean renders through the recorded camera degradations."""
    import json

    import cv2

    from sam.data.capture import degrade_image
    from sam.data.depth import relative_pose

    clean_out, clean = scene
    report = make_scene(tmp_path, views=5, seed=0, size=SIZE, textures="procedural", photometric="hard")
    assert report["points3D"] == clean["points3D"] and np.array_equal(report["overlap"], clean["overlap"])
    a, b = (load_scene_info(o / "scene_info" / "synthetic.npz", o) for o in (clean_out, tmp_path))
    np.testing.assert_array_equal(a.poses, b.poses)
    assert [p.replace(".png", ".jpg") for p in a.image_paths] == list(b.image_paths)
    for k in range(5):
        np.testing.assert_array_equal(read_depth(clean_out / a.depth_paths[k]), read_depth(tmp_path / b.depth_paths[k]))
    gt_lines = (tmp_path / "synthetic" / "pairs_gt.txt").read_text().splitlines()
    assert gt_lines == [l.replace(".png", ".jpg") for l in (clean_out / "synthetic" / "pairs_gt.txt").read_text().splitlines()]
    name0, name1, *vals = gt_lines[0].split()
    np.testing.assert_allclose(np.array(vals[20:], float).reshape(4, 4), relative_pose(b.poses[int(name0[5:8])],
                               b.poses[int(name1[5:8])]), atol=1e-8)   # the JPEG names still index the right cameras

    meta = json.loads((tmp_path / "synthetic" / "scene.json").read_text())
    assert meta["photometric"] == "hard" and len(meta["degradations"]) == 5
    assert len({round(d["ev"], 6) for d in meta["degradations"]}) == 5          # each view its own exposure
    for k, params in enumerate(meta["degradations"]):
        rendered = cv2.imread(str(clean_out / a.image_paths[k]), cv2.IMREAD_GRAYSCALE)
        stored = cv2.imread(str(tmp_path / b.image_paths[k]), cv2.IMREAD_GRAYSCALE)
        expected = degrade_image(rendered, params).astype(np.float32)
        assert not np.array_equal(stored, rendered)
        # the stored JPEG is the degraded render up to JPEG's error at the drawn quality
        assert np.abs(stored.astype(np.float32) - expected).mean() < 6 + (95 - params["jpeg_quality"]) / 5
        assert np.corrcoef(stored.ravel(), expected.ravel())[0, 1] > 0.9


def test_photometric_strength_is_checked_before_any_work(tmp_path):
    result = CliRunner().invoke(app, ["prepare", "synthetic-scene", "--out", str(tmp_path / "s"), "--photometric", "extreme"])
    assert result.exit_code == 1 and "unknown strength 'extreme'" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "s").exists()


def test_room_layout_has_the_same_cameras_and_texture_only_on_boxes_and_posters(scene, room):
    """layout "room": the textured layout's cameras (same seed), painted walls and a low-contrast floor, so far
    fewer keypoints; photos on the boxes and on three posters that lie on their walls, just in front of them."""
    import json

    import cv2

    (tex_out, tex), (room_out, _) = scene, room
    a, b = (load_scene_info(o / "scene_info" / "synthetic.npz", o) for o in (tex_out, room_out))
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.intrinsics, b.intrinsics)
    assert json.loads((room_out / "synthetic" / "scene.json").read_text())["layout"] == "room"

    rng = np.random.default_rng(3)
    textures = [procedural_texture(rng, 256) for _ in range(6)]
    textured = {p.name: p for p in build_planes(textures, np.random.default_rng(0))}
    planes = {p.name: p for p in build_planes(textures, np.random.default_rng(0), "room", np.random.default_rng(1))}
    assert set(planes) - set(textured) == {"poster_0", "poster_1", "poster_2"}
    for name in ("back_wall", "left_wall", "away_wall"):
        assert planes[name].texture.std() < 0.1 * textured[name].texture.std()
    assert planes["ground"].texture.std() < 0.35 * textured["ground"].texture.std()
    for name in ("box_a_0", "box_b_4"):
        np.testing.assert_array_equal(planes[name].texture, textured[name].texture)
    for k, wall in ((0, "back_wall"), (1, "back_wall"), (2, "left_wall")):
        poster, w = planes[f"poster_{k}"], textured[wall]
        normal = -np.cross(w.u, w.v) / w.area     # u x v points out of the room for both walls
        assert np.isclose((poster.origin - w.origin) @ normal, 0.01)
        for corner in (poster.origin, poster.origin + poster.u + poster.v):   # inside the wall's extent
            ab = np.linalg.lstsq(np.stack([w.u, w.v], 1), corner - w.origin, rcond=None)[0]
            assert (ab > 0).all() and (ab < 1).all()
        assert poster.texture.std() > 20

    sift = cv2.SIFT_create()
    counts = [[len(sift.detect(cv2.imread(str(o / p), cv2.IMREAD_GRAYSCALE), None)) for p in info.image_paths[:4]]
              for o, info in ((tex_out, a), (room_out, b))]
    assert sum(counts[1]) < 0.6 * sum(counts[0]) and all(r < 0.8 * t for t, r in zip(*counts)), counts
    assert min(counts[1]) > 20, counts   # the boxes and posters still give keypoints


def test_unknown_layout_is_refused_before_any_work(tmp_path):
    result = CliRunner().invoke(app, ["prepare", "synthetic-scene", "--out", str(tmp_path / "s"), "--layout", "cave"])
    assert result.exit_code == 1 and "unknown layout 'cave'" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "s").exists()
