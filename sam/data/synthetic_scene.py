"""A small 3D scene with exact geometry, in the MegaDepth layout (`samcli prepare synthetic-scene`).

Textured planes (ground, walls, two boxes, and a wall behind the cameras) are rendered by plane-induced
homographies (cv2.warpPerspective, 2x supersampled) with a per-pixel z-buffer, so depth maps and poses are
exact. Views go round the scene from high to low overlap with view 0; the last view looks away (no overlap).
Layout "room" makes it an indoor room rather than a photo collage: painted walls with only a gentle shading, a
low-contrast floor, and the photos only on the boxes (furniture) and on three posters hung on the walls; the
cameras are those of the textured layout of the same seed.
With `photometric` ("moderate" | "hard", the capture presets of `sam.data.capture`) every view is also degraded
as a camera would (exposure, tone curve, defocus, motion blur, noise) and written as JPEG at a drawn quality: the
geometry stays exact, the pixels look like capture rather than like a render.

OUT/
  scene_info/NAME.npz                     D2-Net-style scene info (string arrays, no pickle)
  NAME/dense0/imgs/view_XXX.png           grayscale images (view_XXX.jpg with `photometric`)
  NAME/dense0/depths/view_XXX.h5          dataset "depth" float32 [H, W], 0 = no surface (sky)
  NAME/dense0/sparse/*.txt                COLMAP text model (PINHOLE cameras, COLMAP pixel convention)
  NAME/pairs_gt.txt                       SuperGlue pairs `name0 name1 0 0 K0 K1 T_0to1` (pairs with
                                          overlap > 0.1; K in OpenCV pixel convention, names below imgs/)
  NAME/scene.json                         cameras, planes, textures, seed, each view's degradation
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..io.atomic import atomic_output, write_bytes_atomic, write_text_atomic
from ..io.images import IMAGE_EXTENSIONS, ImageError, read_image
from . import colmap
from .capture import capture_config, degrade_image, encode_jpeg, sample_photometric
from .depth import relative_pose, sample_depth
from .prepare import source_group
from .megadepth import SceneInfo, overlap_matrix, save_scene_info

PHOTO_DIRS = ("/usr/share/backgrounds", "/usr/share/wallpapers")
LAYOUTS = ("textured", "room")
TEXTURE_SIDE = 1024
PAIR_MIN_OVERLAP = 0.1


@dataclass
class Plane:
    """A textured rectangle: X(a, b) = origin + a * u + b * v for a, b in [0, 1]; texture pixel (0, 0) at a = b = 0."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: np.ndarray      # uint8 [h, w]
    shade: float = 1.0
    name: str = ""

    @property
    def area(self) -> float:
        return float(np.linalg.norm(np.cross(self.u, self.v)))


@dataclass
class View:
    K: np.ndarray            # OpenCV pixel intrinsics
    T: np.ndarray            # 4x4 world -> camera
    size: tuple[int, int]    # (W, H)


# ---------------------------------------------------------------- textures
def _photo_candidates(dirs) -> list[Path]:
    """Photos below `dirs`; of a KDE wallpaper package (NAME/contents/images/WxH) only the smallest >= 1024 px."""
    out, packages = [], {}
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            continue
        for p in sorted(d.rglob("*")):
            if p.suffix.lower() not in IMAGE_EXTENSIONS or not p.is_file():
                continue
            if "contents" in p.parts:
                packages.setdefault(p.parts[p.parts.index("contents") - 1], []).append(p)
            else:
                out.append(p)
    for files in packages.values():
        def width(p):
            try:
                return int(p.stem.split("x")[0])
            except ValueError:
                return 10 ** 6
        big = [p for p in files if width(p) >= TEXTURE_SIDE]
        out.append(min(big or files, key=width))
    return sorted(out)


@functools.lru_cache(maxsize=16)
def _read_reduced(path: Path) -> np.ndarray:
    """Grayscale photo with its long side near TEXTURE_SIDE; JPEGs are decoded at reduced size by the DCT
    (PIL's draft mode), which is much faster than decoding 5K wallpapers in full."""
    try:
        from PIL import Image as PILImage

        with PILImage.open(path) as im:
            im.draft("L", (TEXTURE_SIDE, TEXTURE_SIDE // 2))
            img = np.asarray(im.convert("L"))
    except Exception:  # not decodable by PIL: OpenCV's reader, with its clear errors
        img = read_image(path, grayscale=True)
    s = TEXTURE_SIDE / max(img.shape)
    if abs(s - 1) > 0.02:
        img = cv2.resize(img, (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))),
                         interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC)
    img.setflags(write=False)
    return img


@functools.lru_cache(maxsize=64)
def _textured_path(path: Path) -> bool:
    return _textured_enough(_read_reduced(path))


def _textured_enough(gray: np.ndarray, min_keypoints: int = 150) -> bool:
    s = 320 / max(gray.shape)
    small = cv2.resize(gray, (max(1, round(gray.shape[1] * s)), max(1, round(gray.shape[0] * s))), interpolation=cv2.INTER_AREA)
    return len(cv2.SIFT_create(contrastThreshold=0.04).detect(small, None)) >= min_keypoints


def procedural_texture(rng: np.random.Generator, size: int = TEXTURE_SIDE) -> np.ndarray:
    """A SIFT-friendly random texture: multi-scale noise, discs, polygons and lines."""
    img = np.zeros((size, size), np.float32)
    for cells in (4, 16, 64):
        noise = rng.uniform(0, 1, (cells, cells)).astype(np.float32)
        img += cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC) * (60 / np.sqrt(cells))
    img = cv2.normalize(img, None, 40, 200, cv2.NORM_MINMAX)
    for _ in range(120):
        c = tuple(int(x) for x in rng.integers(0, size, 2))
        color = float(rng.uniform(0, 255))
        kind = rng.integers(3)
        if kind == 0:
            cv2.circle(img, c, int(rng.integers(4, size // 14)), color, -1, cv2.LINE_AA)
        elif kind == 1:
            pts = (np.array(c) + rng.integers(-size // 12, size // 12, (int(rng.integers(3, 6)), 2))).astype(np.int32)
            cv2.fillPoly(img, [pts], color, cv2.LINE_AA)
        else:
            d = tuple(int(x) for x in rng.integers(0, size, 2))
            cv2.line(img, c, d, color, int(rng.integers(1, 6)), cv2.LINE_AA)
    img += rng.normal(0, 4, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def load_textures(n: int, rng: np.random.Generator, source: str = "auto") -> tuple[list[np.ndarray], list[str]]:
    """n grayscale textures (TEXTURE_SIDE px long side) and where each came from.
    source: 'auto' (photos of PHOTO_DIRS when there are textured ones, else procedural), 'procedural', or a folder."""
    textures, names, groups = [], [], set()
    if source != "procedural":
        dirs = PHOTO_DIRS if source == "auto" else (source,)
        if source != "auto" and not Path(source).is_dir():
            raise FileNotFoundError(f"texture folder not found: {source}")
        candidates = _photo_candidates(dirs)
        # photographs (JPEG) first: the PNG/WebP backgrounds are mostly drawings and repetitive patterns
        jpeg = [p for p in candidates if p.suffix.lower() in (".jpg", ".jpeg")]
        other = [p for p in candidates if p.suffix.lower() not in (".jpg", ".jpeg")]
        order = [jpeg[k] for k in rng.permutation(len(jpeg))] + [other[k] for k in rng.permutation(len(other))]
        for path in order:
            if len(textures) == n:
                break
            group = source_group(path)
            if group in groups:  # one texture per picture (wallpapers come in several resolutions)
                continue
            try:
                photo = _read_reduced(path)
            except ImageError:
                continue
            if min(photo.shape) >= 64 and _textured_path(path):
                textures.append(photo)
                names.append(str(path))
                groups.add(group)
    while len(textures) < n:
        textures.append(procedural_texture(rng))
        names.append("procedural")
    return textures, names


# ---------------------------------------------------------------- geometry of the scene
def _box(center, size, textures, rng, name) -> list[Plane]:
    """Five faces (no bottom) of an axis-aligned box standing on the ground (world z up)."""
    cx, cy = center
    sx, sy, sz = size
    x0, x1, y0, y1 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
    faces = [  # (origin = top-left corner as seen from outside, u = rightwards, v = downwards)
        ((x0, y0, sz), (sx, 0, 0), (0, 0, -sz), 0.95),   # front (y = y0)
        ((x1, y1, sz), (-sx, 0, 0), (0, 0, -sz), 0.7),   # back
        ((x0, y1, sz), (0, -sy, 0), (0, 0, -sz), 0.8),   # left (x = x0)
        ((x1, y0, sz), (0, sy, 0), (0, 0, -sz), 0.85),   # right
        ((x0, y1, sz), (sx, 0, 0), (0, -sy, 0), 1.1),    # top
    ]
    planes = []
    for k, (o, u, v, shade) in enumerate(faces):
        tex = textures[k % len(textures)]
        # a crop of the photo with the face's aspect ratio, so the texture is not stretched
        aspect = np.linalg.norm(u) / np.linalg.norm(v)
        h, w = tex.shape
        cw, ch = (w, w / aspect) if w / aspect <= h else (h * aspect, h)
        x = int(rng.uniform(0, max(w - cw, 0) + 1e-9))
        y = int(rng.uniform(0, max(h - ch, 0) + 1e-9))
        crop = tex[y:y + max(int(ch), 8), x:x + max(int(cw), 8)]
        planes.append(Plane(np.array(o, float), np.array(u, float), np.array(v, float), crop, shade, f"{name}_{k}"))
    return planes


def check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}: {' | '.join(LAYOUTS)}")


def painted(texture: np.ndarray) -> np.ndarray:
    """A painted surface of the photo's mean grey: only its lightest shading (a blur over an eighth of its side)
    at a tenth of the contrast, so a wall lit unevenly but with nothing to detect on it."""
    x = texture.astype(np.float32)
    shade = cv2.GaussianBlur(x, (0, 0), max(x.shape) / 8)
    out = x.mean() + 0.1 * (shade - shade.mean())
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def low_contrast(texture: np.ndarray, contrast: float = 0.3, blur: float = 2.0) -> np.ndarray:
    """A floor: the photo softened (blur in texture pixels) and at `contrast` of its spread round its mean."""
    x = cv2.GaussianBlur(texture.astype(np.float32), (0, 0), blur)
    return np.clip(x.mean() + contrast * (x - x.mean()) + 0.5, 0, 255).astype(np.uint8)


def _posters(textures, rng) -> list[Plane]:
    """Two posters on the back wall and one on the left wall, a centimetre in front of them (a separate plane
    each, so the z-buffer and depth maps stay exact)."""
    out = []
    for k, (tex, (w, h)) in enumerate(zip(textures, [(1.6, 1.1), (1.0, 1.3), (1.3, 0.9)])):
        top = rng.uniform(2.6, 3.5)
        if k < 2:   # back wall (y = 5, seen from -y): u along +x
            x0 = rng.uniform(-4.5, -0.5 - w) if k == 0 else rng.uniform(0.5, 4.5 - w)
            origin, u = np.array([x0, 4.99, top]), np.array([w, 0, 0])
        else:       # left wall (x = -5, seen from +x): u along -y
            y0 = rng.uniform(-2.5 + w, 4.5)
            origin, u = np.array([-4.99, y0, top]), np.array([0, -w, 0])
        th, tw = tex.shape
        ch, cw = (th, int(th * w / h)) if th * w / h <= tw else (int(tw * h / w), tw)
        crop = tex[(th - ch) // 2:(th - ch) // 2 + ch, (tw - cw) // 2:(tw - cw) // 2 + cw]
        out.append(Plane(origin, u, np.array([0, 0, -h]), crop, 1.0, f"poster_{k}"))
    return out


def build_planes(textures: list[np.ndarray], rng: np.random.Generator, layout: str = "textured",
                 poster_rng: np.random.Generator | None = None) -> list[Plane]:
    """Ground, back and left walls, two boxes, and a wall behind the cameras (for the no-overlap view).
    layout "room": the walls painted, the ground low-contrast, and three posters (drawn by `poster_rng`) on the walls."""
    check_layout(layout)
    t = textures
    room = layout == "room"
    ground, back, left, away = (low_contrast(t[0]), painted(t[1]), painted(t[2]), painted(t[5])) if room \
        else (t[0], t[1], t[2], t[5])
    planes = [
        Plane(np.array([-5.0, -3.0, 0.0]), np.array([10.0, 0, 0]), np.array([0, 8.0, 0]), ground, 0.9, "ground"),
        Plane(np.array([-5.0, 5.0, 4.0]), np.array([10.0, 0, 0]), np.array([0, 0, -4.0]), back, 1.0, "back_wall"),
        Plane(np.array([-5.0, -3.0, 4.0]), np.array([0, 8.0, 0]), np.array([0, 0, -4.0]), left, 0.8, "left_wall"),
        Plane(np.array([-8.0, -12.0, 6.0]), np.array([16.0, 0, 0]), np.array([0, 0, -6.0]), away, 1.0, "away_wall"),
    ]
    planes += _box((-1.5, 1.8), (1.6, 1.2, 1.3), [t[3]], rng, "box_a")
    planes += _box((1.6, 0.6), (1.0, 1.0, 2.0), [t[4]], rng, "box_b")
    if room:
        planes += _posters([t[1], t[2], t[5]], poster_rng or np.random.default_rng(0))
    return planes


def look_at(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 world -> camera pose of an OpenCV camera (x right, y down, z forward) at `position` facing `target`."""
    position, target = np.asarray(position, float), np.asarray(target, float)
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ position
    return T


def default_cameras(views: int, size=(640, 480), rng=None) -> list[View]:
    """`views - 1` cameras on an arc round the scene (azimuth 0 to 95 degrees, gaze sweeping from the right box
    to the left wall, varying distance: overlap with view 0 from high to low), then one camera looking away
    from the scene (overlap 0 with the others)."""
    rng = rng or np.random.default_rng(0)
    W, H = size
    f = 0.8 * W
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    n_arc = max(views - 1, 1)
    out = []
    for k in range(n_arc):
        frac = k / max(n_arc - 1, 1)
        phi = np.deg2rad(95 * frac)          # round the scene, and the gaze sweeps from right to left
        radius = 6.5 - 2.0 * frac + (0.6 if k % 2 else 0.0)
        target = np.array([1.2 - 4.0 * frac, 1.2 + 1.8 * frac, 0.9])
        pos = np.array([target[0] + radius * np.sin(phi), target[1] - radius * np.cos(phi), 1.8 + 0.4 * (k % 2)])
        out.append(View(K.copy(), look_at(pos + rng.uniform(-0.1, 0.1, 3), target + rng.uniform(-0.1, 0.1, 3)), size))
    if views > 1:
        pos = np.array([0.0, -5.5, 2.0]) + rng.uniform(-0.15, 0.15, 3)
        out.append(View(K.copy(), look_at(pos, pos + np.array([0.1, -1.0, -0.15])), size))
    return out[:views]


# ---------------------------------------------------------------- rendering
def plane_homography(plane: Plane, K: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Texture pixels (pixel centres) -> image pixels of the camera (K pixel intrinsics, T world -> camera)."""
    h, w = plane.texture.shape
    R, t = T[:3, :3], T[:3, 3]
    A = np.array([[1 / w, 0, 0.5 / w], [0, 1 / h, 0.5 / h], [0, 0, 1.0]])
    return K @ np.stack([R @ plane.u, R @ plane.v, R @ plane.origin + t], 1) @ A


def pixel_rays(K: np.ndarray, size) -> np.ndarray:
    """[H, W, 3] rays K^-1 (x, y, 1) of every pixel centre (z = 1)."""
    W, H = size
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return (np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T).astype(np.float64)


def plane_depth(plane: Plane, T: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """z of the plane's surface along each ray [H, W, 3] of `pixel_rays`; inf outside the rectangle or behind."""
    R, t = T[:3, :3], T[:3, 3]
    u, v, o = R @ plane.u, R @ plane.v, R @ plane.origin + t
    # (a, b, 1) ~ [u v o]^-1 X for X = z * ray on the plane
    M = np.stack([u, v, o], 1)
    if abs(np.linalg.det(M)) < 1e-12:  # the camera centre lies on the plane: seen edge-on
        return np.full(rays.shape[:2], np.inf)
    M_inv = np.linalg.inv(M)
    abw = rays @ M_inv.T
    n = np.cross(u, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (n @ o) / (rays @ n)
        a, b = abw[..., 0] / abw[..., 2], abw[..., 1] / abw[..., 2]
    ok = np.isfinite(z) & (z > 1e-3) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
    return np.where(ok, z, np.inf)


def render(planes: list[Plane], view: View, supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(gray image uint8 [H, W], depth float32 [H, W], 0 where no surface) of one view."""
    W, H = view.size
    s = supersample
    S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]])  # pixel centres of the fine grid
    K_fine, size_fine = S @ view.K, (W * s, H * s)
    yy = np.linspace(0, 1, H * s, dtype=np.float32)[:, None]
    image = np.broadcast_to(170 + 50 * yy, (H * s, W * s)).astype(np.float32)  # sky: a plain gradient
    zfine = np.full((H * s, W * s), np.inf)
    depth = np.full((H, W), np.inf)
    rays, rays_fine = pixel_rays(view.K, view.size), pixel_rays(K_fine, size_fine)
    for plane in planes:
        depth = np.minimum(depth, plane_depth(plane, view.T, rays))
        z = plane_depth(plane, view.T, rays_fine)
        closer = z < zfine
        if not closer.any():
            continue
        Hm = plane_homography(plane, K_fine, view.T)
        warped = cv2.warpPerspective(plane.texture, Hm, size_fine, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        image[closer] = np.clip(warped[closer].astype(np.float32) * plane.shade, 0, 255)
        zfine[closer] = z[closer]
    image = cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return np.clip(image + 0.5, 0, 255).astype(np.uint8), depth


def surface_points(planes: list[Plane], density: float, rng: np.random.Generator) -> np.ndarray:
    """Random points on the planes, `density` per square unit: the scene's '3D points' [P, 3]."""
    pts = []
    for p in planes:
        n = max(4, int(round(p.area * density)))
        a, b = rng.uniform(0, 1, (2, n))
        pts.append(p.origin + a[:, None] * p.u + b[:, None] * p.v)
    return np.concatenate(pts)


def observe(points: np.ndarray, view: View, depth: np.ndarray, tolerance: float = 0.01):
    """Which 3D points the view sees (in the image, in front, not occluded per its depth map) and where.
    -> (ids [n], pixels [n, 2] in OpenCV pixels)."""
    X = points @ view.T[:3, :3].T + view.T[:3, 3]
    z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (X @ view.K.T)[:, :2] / z[:, None]
    d, valid = sample_depth(depth, np.where((z > 1e-6)[:, None], p, -1.0))
    seen = valid & (z > 1e-6) & (np.abs(z - d) <= tolerance * z)
    ids = np.nonzero(seen)[0]
    return ids, p[ids]


# ---------------------------------------------------------------- the whole scene on disk
def make_scene(out, views: int = 6, seed: int = 0, size=(640, 480), name: str = "synthetic", textures: str = "auto",
               point_density: float = 40.0, cameras: list[View] | None = None, overwrite: bool = False,
               progress=None, photometric: str | None = None, layout: str = "textured") -> dict:
    """Render the scene into `out` (layout in the module docstring). Returns a summary with the overlap matrix.
    photometric: None (clean PNG renders) or a capture strength ("moderate", "hard") each view is degraded by.
    layout: "textured" (photos on every surface) or "room" (painted walls, posters; the same cameras)."""
    import h5py

    out = Path(out)
    scene_dir = out / name
    if scene_dir.exists() and any(scene_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{scene_dir} exists (use --overwrite to replace it)")
    if views < 1:
        raise ValueError("--views must be at least 1")
    W, H = size
    if W < 32 or H < 32:
        raise ValueError(f"image size {W}x{H} is too small (32x32 at least)")
    camera_cfg = capture_config(photometric) if photometric else None  # unknown strengths fail before any work
    check_layout(layout)  # before any work, as the strength
    rng = np.random.default_rng(seed)
    # the degradations draw from their own stream, so a scene's geometry and textures do not depend on them
    photo_rng = np.random.default_rng([seed, 1])
    tex, tex_names = load_textures(6, rng, textures)
    # the posters draw from their own stream, so both layouts of a seed have the same boxes and cameras
    planes = build_planes(tex, rng, layout, np.random.default_rng([seed, 2]))
    cams = cameras or default_cameras(views, size, rng)
    dense = scene_dir / "dense0"
    for sub in ("imgs", "depths", "sparse"):
        (dense / sub).mkdir(parents=True, exist_ok=True)
    points = surface_points(planes, point_density, rng)
    model_views, depth_paths, image_paths, observations, degradations = [], [], [], [], []
    for k, view in enumerate(cams):
        img, depth = render(planes, view)
        stem = f"view_{k:03d}"
        if camera_cfg is None:
            fname, data = f"{stem}.png", cv2.imencode(".png", img)[1].tobytes()
        else:
            params = sample_photometric(camera_cfg, photo_rng)
            fname, data = f"{stem}.jpg", encode_jpeg(degrade_image(img, params), params["jpeg_quality"])
            degradations.append(params)
        write_bytes_atomic(dense / "imgs" / fname, data)
        with atomic_output(dense / "depths" / f"{stem}.h5") as tmp, h5py.File(tmp, "w") as f:
            f.create_dataset("depth", data=depth, compression="gzip", compression_opts=1)
        ids, pix = observe(points, view, depth)
        observations.append(ids)
        # COLMAP's pixel convention: the centre of the top-left pixel is (0.5, 0.5)
        K_pixel_centres = view.K + np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
        model_views.append(colmap.ModelView(fname, (int(view.size[0]), int(view.size[1])), K_pixel_centres, view.T,
                                            ids + 1, pix + 0.5))
        image_paths.append(str((dense / "imgs" / fname).relative_to(out)))
        depth_paths.append(str((dense / "depths" / f"{stem}.h5").relative_to(out)))
        if progress:
            progress()
    used = np.unique(np.concatenate(observations)) if observations else np.zeros(0, np.int64)
    colmap.write_model(dense / "sparse", model_views, {int(i) + 1: points[i] for i in used})
    overlap = overlap_matrix(observations)
    K_colmap = np.stack([v.K for v in model_views])
    poses = np.stack([v.T for v in cams])
    scale_pts = []
    for k, ids in enumerate(observations):
        X = points[ids] @ cams[k].T[:3, :3].T + cams[k].T[:3, 3]
        scale_pts.append((ids.astype(np.int64), cams[k].K[0, 0] / X[:, 2]))
    info = SceneInfo(name, image_paths, depth_paths, K_colmap, poses, overlap,
                     np.array([v.size for v in cams], np.int64), None, scale_pts)
    save_scene_info(out / "scene_info" / f"{name}.npz", info)
    lines = []
    for i in range(len(cams)):
        for j in range(i + 1, len(cams)):
            if min(overlap[i, j], overlap[j, i]) > PAIR_MIN_OVERLAP:
                T01 = relative_pose(cams[i].T, cams[j].T)
                vals = [*cams[i].K.ravel(), *cams[j].K.ravel(), *T01.ravel()]
                lines.append(f"{model_views[i].name} {model_views[j].name} 0 0 " + " ".join(f"{v:.10g}" for v in vals))
    write_text_atomic(scene_dir / "pairs_gt.txt", "\n".join(lines) + ("\n" if lines else ""))
    meta = {"name": name, "seed": seed, "size": list(size), "textures": tex_names,
            "cameras": [{"K": v.K.tolist(), "T_world_to_cam": v.T.tolist()} for v in cams],
            "planes": [{"name": p.name, "origin": p.origin.tolist(), "u": p.u.tolist(), "v": p.v.tolist()} for p in planes],
            "overlap": overlap.tolist(), "photometric": photometric, "degradations": degradations, "layout": layout}
    write_text_atomic(scene_dir / "scene.json", json.dumps(meta, indent=1) + "\n")
    return {"scene_dir": scene_dir, "views": len(cams), "points3D": len(used), "pairs_gt": len(lines),
            "overlap": overlap, "textures": tex_names}
