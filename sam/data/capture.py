"""Capture pairs: photos -> image pairs as a camera sees them, scored end to end by `samcli eval image-pairs`.

The project's validation pairs (sam.data.homography, `samcli prepare homography`) store features of grayscale
640x480 views; users give `samcli match-pairs` JPEG files from a camera. A capture set is what they give: JPEG
images, an hloc pairs file and the true homography of each pair, so the evaluation runs the user's pipeline
(extraction at match-pairs' own resize and keypoint defaults, hloc files) and nothing of the pair-file path.

Geometry (`sample_capture_geometry`): the photo is the scene, a plane in front of camera 0; image 0 is an
axis-aligned crop of it. Camera 1 is camera 0 turned about its centre (roll: in-plane rotation; pitch and yaw:
out-of-plane tilt), zoomed (focal-length ratio) and panned (principal-point shift), so
H_0to1 = K1 R K0^-1 (`camera_homography`), the exact homography of a turned camera for any scene. What camera 1
sees beyond the photo is black. The crop is as large as the photo allows for both views to stay inside it, never
below `min_scale` photo pixels per image pixel (no visibly upsampled images); a draw that leaves less than
`min_photo` of image 1 on the photo, or less than `min_overlap` of either image seen by the other, or that puts a
point of either image behind the other camera, is drawn again. With probability `swap` the two images exchange
roles (H inverted), so the tilted, black-bordered view is not always image 1. Image sizes are camera sizes
(1024x768 .. 1600x1200), no larger than the photo: the learned features' 1024 px and SIFT's 1600 px downscaling
of match-pairs both take part.

Photometry (`sample_photometric` / `degrade_image`), drawn for each image of a pair independently, in linear light:
defocus (Gaussian) and motion blur, exposure gain (EV stops) and white balance, sensor noise (shot + read, per
channel), clipping (saturation), a tone-curve gamma, 8 bits; then JPEG at a quality drawn in `jpeg_quality`, the
quality the file is written at (`encode_jpeg`).

Why not sam.data.homography's sampler and photometric_augment: its corner jitter has no tilt angle, its view 0 is
the largest crop whatever view 1 needs (a zoom-out of 0.5 is rejected until a milder zoom is drawn), and its
photometric change is grayscale, applies JPEG to 40 % of images at quality 20-95 and returns no parameters to
record. Shared with the rest of the project: sam.geometry (warp_points), sam.io.images (list_images,
decode_image), sam.io.hloc (pairs files, pair names), sam.io.atomic.

Files of a set OUT (`write_capture_set`): OUT/images/pNNNN_0.jpg, pNNNN_1.jpg; OUT/pairs.txt ('name0 name1' per
line); OUT/homographies.h5 (one 3x3 float64 dataset per pair at hloc.pair_name(name0, name1): H from image 0 to
image 1 in pixels); OUT/capture.json (command settings, seed, photos, each pair's draw). The set is written into a
temporary folder and renamed into place: an interrupted run leaves no half set. The same photos, seed and settings
give the same files, byte for byte.

The validation sets of the project (issue #44), from the held-out photos of the project's split (the photos of
`data/split/val_rootsift.h5`; tools/make_aliked_data.sh, step "photo split", after installing Debian's wallpaper
packages it lists):

    samcli prepare homography --images /usr/share/wallpapers --images /usr/share/backgrounds \
        --images /usr/share/desktop-base --features rootsift --out data/split/train_rootsift.h5 \
        --val-out data/split/val_rootsift.h5 --num-pairs 1000 --val-fraction 0.15 --seed 3
    python tools/link_training_photos.py data/split/val_rootsift.h5 data/val_photos
    samcli prepare capture-pairs --images data/val_photos --out data/capture_val/moderate --num-pairs 150 \
        --seed 441 --strength moderate
    samcli prepare capture-pairs --images data/val_photos --out data/capture_val/hard --num-pairs 150 \
        --seed 442 --strength hard
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..cancel import check_cancelled
from ..geometry import warp_points
from ..io import hloc
from ..io.images import ImageError, decode_image, list_images

FORMAT = "sam-capture-pairs"
FORMAT_VERSION = 1
PAIRS_FILE, IMAGES_DIR, HOMOGRAPHIES_FILE, SETTINGS_FILE = "pairs.txt", "images", "homographies.h5", "capture.json"
SOURCE_LONG_SIDE = 3840  # photos are decoded and kept at most this large (the largest view is 1600 px)
MIN_PHOTO_SIZE = (640, 480)  # smaller pictures (icons, screenshots) are no camera's view: skipped
CAMERA_SIZES = ((1024, 768), (1280, 960), (1600, 1200), (1280, 720), (1600, 900))


@dataclass(frozen=True)
class CaptureConfig:
    """Bounds of every draw (uniform unless said otherwise). Angles in degrees."""

    # geometry: camera 1 = camera 0 turned, zoomed and panned
    max_roll: float = 45.0                  # in-plane rotation, +-
    max_tilt: float = 30.0                  # out-of-plane rotation about the x and the y axis, each +-
    zoom: tuple[float, float] = (0.5, 2.0)  # focal length of camera 1 / camera 0 (log-uniform)
    translation: float = 0.15               # principal-point shift, fraction of the image side, +-
    fov: float = 60.0                       # horizontal field of view of camera 0
    sizes: tuple = CAMERA_SIZES             # (W, H) of both images, one drawn per pair among those the photo fills
    crop: tuple[float, float] = (0.75, 1.0) # image 0's crop relative to the largest both views allow
    min_scale: float = 0.8                  # photo pixels per image-0 pixel, at least
    min_photo: float = 0.5                  # fraction of each image showing the photo, at least
    min_overlap: float = 0.15               # fraction of each image seen by the other camera, at least
    swap: float = 0.5                       # probability that image 0 and image 1 exchange roles
    # photometry, each image independently
    exposure: float = 1.5                   # exposure change, EV stops +-
    white_balance: float = 0.1              # per-channel gain 1 +- this
    gamma: float = 0.35                     # tone-curve exponent exp(U(-gamma, gamma))
    defocus: tuple[float, float] = (0.5, 2.5)  # Gaussian blur sigma (px) ...
    defocus_p: float = 0.5                  # ... drawn with this probability
    motion: tuple[float, float] = (3.0, 15.0)  # motion-blur length (px) ...
    motion_p: float = 0.3                   # ... drawn with this probability
    read_noise: tuple[float, float] = (0.001, 0.012)  # sensor read-noise sd, linear light in [0, 1]
    shot_noise: float = 0.004               # shot-noise variance per unit of linear light, at most
    jpeg_quality: tuple[int, int] = (40, 95)  # JPEG quality the image is written at (inclusive)
    photometric: bool = True                # False: no blur, exposure, noise or tone change (JPEG still applies)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "CaptureConfig":
        d = dict(d)
        for key in ("zoom", "crop", "defocus", "motion", "read_noise", "jpeg_quality"):
            d[key] = tuple(d[key])
        d["sizes"] = tuple(tuple(s) for s in d["sizes"])
        return CaptureConfig(**d)


STRENGTHS = {
    "hard": CaptureConfig(),
    "moderate": CaptureConfig(max_roll=20.0, max_tilt=15.0, zoom=(0.7, 1.4), translation=0.1, min_photo=0.7,
                              min_overlap=0.3, exposure=0.75, white_balance=0.05, gamma=0.2, defocus=(0.5, 1.5),
                              defocus_p=0.3, motion=(3.0, 9.0), motion_p=0.2, read_noise=(0.001, 0.006),
                              shot_noise=0.002, jpeg_quality=(60, 95)),
}


def capture_config(strength: str, **overrides) -> CaptureConfig:
    if strength not in STRENGTHS:
        raise ValueError(f"unknown strength '{strength}': choose one of {', '.join(STRENGTHS)}")
    return replace(STRENGTHS[strength], **overrides)


# ---------------------------------------------------------------- geometry
def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(roll) Rx(pitch) Ry(yaw), angles in degrees (camera axes: x right, y down, z forward)."""
    r, p, y = np.deg2rad([roll, pitch, yaw])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    return Rz @ Rx @ Ry


def camera_homography(size: tuple[int, int], roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0,
                      zoom: float = 1.0, shift: tuple[float, float] = (0.0, 0.0), fov: float = 60.0) -> np.ndarray:
    """H_0to1 = K1 R K0^-1 (pixels, normalised to H[2, 2] = 1) of a camera of `size` (W, H) and horizontal field of
    view `fov` turned by (roll, pitch, yaw) degrees, its focal length multiplied by `zoom` and its principal point
    moved by `shift` (fractions of W and H)."""
    w, h = size
    f = (w / 2) / math.tan(math.radians(fov) / 2)
    K0 = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    K1 = np.array([[zoom * f, 0, w / 2 + shift[0] * w], [0, zoom * f, h / 2 + shift[1] * h], [0, 0, 1.0]])
    H = K1 @ rotation_matrix(roll, pitch, yaw) @ np.linalg.inv(K0)
    return H / H[2, 2]


def sample_camera_motion(cfg: CaptureConfig, rng: np.random.Generator) -> dict:
    """Roll, pitch, yaw (degrees), zoom and principal-point shift of camera 1 relative to camera 0."""
    lo, hi = cfg.zoom
    return {"roll": float(rng.uniform(-cfg.max_roll, cfg.max_roll)),
            "pitch": float(rng.uniform(-cfg.max_tilt, cfg.max_tilt)),
            "yaw": float(rng.uniform(-cfg.max_tilt, cfg.max_tilt)),
            "zoom": float(np.exp(rng.uniform(np.log(lo), np.log(hi)))),
            "shift": [float(v) for v in rng.uniform(-cfg.translation, cfg.translation, 2)]}


def _corners(w: float, h: float) -> np.ndarray:
    return np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)


def _in_front(H: np.ndarray, w: float, h: float) -> bool:
    """Every point of the w x h image maps with a positive projective depth (it is in front of the other camera);
    the depth is affine in the pixel, so the corners decide."""
    return bool((np.c_[_corners(w, h), np.ones(4)] @ H[2] > 1e-6).all())


def _grid(w: int, h: int, n: int = 24) -> np.ndarray:
    xs, ys = (np.arange(n) + 0.5) / n * w, (np.arange(n) + 0.5) / n * h
    return np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)


def _inside(points: np.ndarray, w: float, h: float) -> np.ndarray:
    return (points[:, 0] >= 0) & (points[:, 0] <= w) & (points[:, 1] >= 0) & (points[:, 1] <= h)


def choose_size(photo_wh: tuple[int, int], cfg: CaptureConfig, rng: np.random.Generator) -> tuple[int, int]:
    """One of cfg.sizes that the photo fills at 1:1 or better; for a small photo, the largest 4:3 size inside it."""
    W, H = photo_wh
    fitting = [tuple(s) for s in cfg.sizes if s[0] <= W and s[1] <= H]
    if fitting:
        return fitting[int(rng.integers(len(fitting)))]
    s = min(W / 4, H / 3)
    return max(16, int(4 * s) // 8 * 8), max(12, int(3 * s) // 8 * 8)


def sample_capture_geometry(photo_wh: tuple[int, int], cfg: CaptureConfig, rng: np.random.Generator,
                            attempts: int = 100) -> dict:
    """One pair's geometry on a photo of `photo_wh` (W, H): {"size", "H_src0", "H_src1" (photo -> image pixels),
    "H_0to1", "motion", "swapped", "scale" (photo px per image-0 px), "photo_fraction", "overlap"}. Draws until the
    constraints of CaptureConfig hold; ValueError after `attempts` draws (a photo far too small for the size)."""
    Wp, Hp = photo_wh
    size = choose_size(photo_wh, cfg, rng)
    w, h = size
    grid = _grid(w, h)
    k_fit = min(Wp / w, Hp / h)  # the largest crop of image 0 alone
    for _ in range(attempts):
        motion = sample_camera_motion(cfg, rng)
        H = camera_homography(size, motion["roll"], motion["pitch"], motion["yaw"], motion["zoom"],
                              tuple(motion["shift"]), cfg.fov)
        Hinv = np.linalg.inv(H)
        crop = float(rng.uniform(*cfg.crop))
        u = float(rng.random())
        v = float(rng.random())
        if not (_in_front(H, w, h) and _in_front(Hinv, w, h)):
            continue
        foot = warp_points(_corners(w, h), Hinv)  # image 1's footprint in image-0 pixels
        x0, y0 = np.minimum(foot.min(0), 0)
        x1, y1 = np.maximum(foot.max(0), [w, h])
        k = min(k_fit, Wp / (x1 - x0), Hp / (y1 - y0)) * crop
        if k < cfg.min_scale:  # both views cannot fit: image 0 stays inside the photo, image 1 sees black beyond it
            k = min(cfg.min_scale, k_fit)
        # place the union of both views inside the photo where it fits, else image 0 alone
        lo = np.array([-k * x0, -k * y0])
        hi = np.array([Wp - k * x1, Hp - k * y1])
        lo0, hi0 = np.zeros(2), np.array([Wp - k * w, Hp - k * h])
        lo, hi = np.where(lo <= hi, lo, lo0), np.where(lo <= hi, hi, hi0)
        lo, hi = np.maximum(lo, lo0), np.minimum(hi, hi0)
        offset = lo + np.array([u, v]) * np.maximum(hi - lo, 0)
        H_src0 = np.array([[1 / k, 0, -offset[0] / k], [0, 1 / k, -offset[1] / k], [0, 0, 1.0]])
        H_src1 = H @ H_src0
        photo_fraction = float(_inside(warp_points(grid, np.linalg.inv(H_src1)), Wp, Hp).mean())
        seen0 = float(_inside(warp_points(grid, H), w, h).mean())     # image 0 seen by camera 1
        seen1 = float(_inside(warp_points(grid, Hinv), w, h).mean())  # image 1 seen by camera 0
        if photo_fraction < cfg.min_photo or min(seen0, seen1) < cfg.min_overlap:
            continue
        swapped = bool(rng.random() < cfg.swap)
        out = {"size": [w, h], "H_src0": H_src0, "H_src1": H_src1, "H_0to1": H, "motion": motion, "swapped": swapped,
               "scale": float(k), "photo_fraction": [1.0, photo_fraction], "overlap": [seen0, seen1]}
        if swapped:
            out.update(H_src0=H_src1, H_src1=H_src0, H_0to1=Hinv / Hinv[2, 2], photo_fraction=[photo_fraction, 1.0],
                       overlap=[seen1, seen0])
        return out
    raise ValueError(f"no camera draw fits a {Wp}x{Hp} photo in {attempts} attempts")


def render_view(photo: np.ndarray, H_src: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The image of `size` (W, H) that H_src (photo -> image pixels) gives, black outside the photo. Where the view
    shrinks the photo, the photo is first reduced by area averaging (a camera's pixels integrate light; bilinear
    sampling alone would alias)."""
    w, h = size
    centre = np.array([[w / 2, h / 2], [w / 2 + 1, h / 2], [w / 2, h / 2 + 1]])
    back = warp_points(centre, np.linalg.inv(H_src))  # photo pixels per image pixel at the centre
    (ax, ay), (bx, by) = back[1] - back[0], back[2] - back[0]
    ratio = math.sqrt(abs(ax * by - ay * bx))
    if ratio > 1.25:
        ph, pw = photo.shape[:2]
        small = cv2.resize(photo, (max(1, round(pw / ratio)), max(1, round(ph / ratio))), interpolation=cv2.INTER_AREA)
        S = np.diag([small.shape[1] / pw, small.shape[0] / ph, 1.0])
        photo, H_src = small, H_src @ np.linalg.inv(S)
    return cv2.warpPerspective(photo, H_src, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


# ---------------------------------------------------------------- photometry
def sample_photometric(cfg: CaptureConfig, rng: np.random.Generator) -> dict:
    """The degradation of one image: every value `degrade_image` needs, JSON-serialisable."""
    p = {"defocus_sigma": 0.0, "motion_length": 0.0, "motion_angle": 0.0, "ev": 0.0, "white_balance": [1.0, 1.0, 1.0],
         "read_noise": 0.0, "shot_noise": 0.0, "gamma": 1.0, "noise_seed": int(rng.integers(2**31))}
    if cfg.photometric:
        if rng.random() < cfg.defocus_p:
            p["defocus_sigma"] = float(rng.uniform(*cfg.defocus))
        if rng.random() < cfg.motion_p:
            p["motion_length"] = float(rng.uniform(*cfg.motion))
            p["motion_angle"] = float(rng.uniform(0, 180))
        p["ev"] = float(rng.uniform(-cfg.exposure, cfg.exposure))
        p["white_balance"] = [float(v) for v in 1 + rng.uniform(-cfg.white_balance, cfg.white_balance, 3)]
        p["read_noise"] = float(rng.uniform(*cfg.read_noise))
        p["shot_noise"] = float(rng.uniform(0, cfg.shot_noise))
        p["gamma"] = float(np.exp(rng.uniform(-cfg.gamma, cfg.gamma)))
    lo, hi = cfg.jpeg_quality
    p["jpeg_quality"] = int(rng.integers(lo, hi + 1))
    return p


def motion_kernel(length: float, angle: float) -> np.ndarray:
    """A normalised line kernel of `length` pixels at `angle` degrees, centred (the image does not shift)."""
    k = int(math.ceil(length)) | 1
    kernel = np.zeros((k, k), np.float32)
    c = (k - 1) / 2
    dx, dy = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    for t in np.linspace(-(length - 1) / 2, (length - 1) / 2, 4 * k):
        x, y = c + t * dx, c + t * dy  # bilinear splat of a sample of the line
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        for xi, yi, wgt in ((x0, y0, (1 - x + x0) * (1 - y + y0)), (x0 + 1, y0, (x - x0) * (1 - y + y0)),
                            (x0, y0 + 1, (1 - x + x0) * (y - y0)), (x0 + 1, y0 + 1, (x - x0) * (y - y0))):
            if 0 <= xi < k and 0 <= yi < k:
                kernel[yi, xi] += wgt
    return kernel / kernel.sum()


def degrade_image(image: np.ndarray, params: dict) -> np.ndarray:
    """uint8 image (gray or BGR) through a camera (see the module docstring), as `params` (sample_photometric) say;
    the same image and params give the same pixels. JPEG is left to `encode_jpeg`."""
    x = (image.astype(np.float32) / 255.0) ** 2.2  # linear light
    if params["defocus_sigma"] > 0:
        x = cv2.GaussianBlur(x, (0, 0), params["defocus_sigma"])
    if params["motion_length"] > 1:
        x = cv2.filter2D(x, -1, motion_kernel(params["motion_length"], params["motion_angle"]))
    gain = 2.0 ** params["ev"]
    if x.ndim == 3:
        x = x * (gain * np.asarray(params["white_balance"], np.float32)[: x.shape[2]])
    else:
        x = x * gain
    if params["read_noise"] > 0 or params["shot_noise"] > 0:
        rng = np.random.default_rng(params["noise_seed"])
        sd = np.sqrt(params["shot_noise"] * np.clip(x, 0, 1) + params["read_noise"] ** 2)
        x = x + sd * rng.standard_normal(x.shape, dtype=np.float32)
    x = np.clip(x, 0, 1) ** (params["gamma"] / 2.2)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def make_capture_pair(photo: np.ndarray, cfg: CaptureConfig, rng: np.random.Generator) -> dict:
    """One pair from a photo (uint8, gray or BGR): {"image0", "image1" (degraded, before JPEG), "H_0to1",
    "record" (what capture.json keeps of the draw)}."""
    geo = sample_capture_geometry((photo.shape[1], photo.shape[0]), cfg, rng)
    size = tuple(geo["size"])
    p0, p1 = sample_photometric(cfg, rng), sample_photometric(cfg, rng)
    image0 = degrade_image(render_view(photo, geo["H_src0"], size), p0)
    image1 = degrade_image(render_view(photo, geo["H_src1"], size), p1)
    record = {k: geo[k] for k in ("size", "motion", "swapped", "scale", "photo_fraction", "overlap")}
    record.update(H_src0=geo["H_src0"].tolist(), H_src1=geo["H_src1"].tolist(), photometric=[p0, p1])
    return {"image0": image0, "image1": image1, "H_0to1": geo["H_0to1"], "record": record}


# ---------------------------------------------------------------- photos and the set
def load_photo(path) -> np.ndarray:
    """BGR uint8, at most SOURCE_LONG_SIDE on its long side."""
    img, _ = decode_image(path, grayscale=False)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    h, w = img.shape[:2]
    s = SOURCE_LONG_SIDE / max(h, w)
    if s < 1:
        img = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    if min(img.shape[:2]) < 64:
        raise ImageError(f"photo too small: {path}")
    return img


def pair_names(i: int) -> tuple[str, str]:
    return f"p{i:04d}_0.jpg", f"p{i:04d}_1.jpg"


def write_homographies(path, homographies: dict) -> None:
    """{(name0, name1): H} into an h5 file, one (3, 3) float64 dataset per pair at hloc.pair_name(name0, name1)."""
    import h5py

    with h5py.File(path, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = FORMAT_VERSION
        for (n0, n1), H in homographies.items():
            f.create_dataset(hloc.pair_name(n0, n1), data=np.asarray(H, np.float64))


def read_homography_matrix(f, n0: str, n1: str, source) -> np.ndarray:
    """The H of pair (n0, n1) from an open homographies.h5: ValueError (one line) when missing or not an invertible
    finite 3x3 matrix."""
    import h5py

    key = hloc.pair_name(n0, n1)
    obj = f.get(key)
    if not isinstance(obj, h5py.Dataset):
        raise ValueError(f"{source} has no homography for pair {n0} {n1}")
    try:
        H = np.asarray(obj[()], np.float64)
    except (OSError, TypeError, ValueError) as e:
        raise ValueError(f"{source}: the homography of pair {n0} {n1} cannot be read ({e})") from None
    if H.shape != (3, 3) or not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-12:
        raise ValueError(f"{source}: the homography of pair {n0} {n1} is not an invertible 3x3 matrix")
    return H


def read_homographies(path, pairs) -> dict:
    """{(name0, name1): H_0to1} of every pair of `pairs` from a homographies.h5 (write_homographies)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"homographies not found: {path}")
    with hloc.open_h5(path) as f:
        return {(n0, n1): read_homography_matrix(f, n0, n1, path) for n0, n1 in pairs}


def _finish_dir(tmp: Path, out: Path, overwrite: bool) -> None:
    """Move the finished set `tmp` to `out` (an old set there is removed only now, with `overwrite`)."""
    old = None
    if out.exists():
        if any(out.iterdir()):
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
        else:
            out.rmdir()
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_capture_set(image_dirs, out, num_pairs: int, seed: int = 0, strength: str = "hard",
                      cfg: CaptureConfig | None = None, overwrite: bool = False, progress=None) -> dict:
    """A capture set of `num_pairs` pairs from the photos below `image_dirs` into the folder `out` (see the module
    docstring). Photos are used once per file content (links and copies count once), and only readable ones of at
    least MIN_PHOTO_SIZE. Pair i is drawn from photo order[i * n // num_pairs] of a seeded permutation of the n
    photos, with its own generator (seed, i). Returns counts and the files skipped (unreadable, too small, copies)."""
    out = Path(out)
    if num_pairs < 1:
        raise ValueError(f"--num-pairs must be at least 1, not {num_pairs}")
    cfg = cfg or capture_config(strength)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file: give a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (use --overwrite to replace it)")
    photos = list_images(image_dirs)
    readable, unreadable, small, duplicates, seen = [], [], [], [], set()
    for p in photos:
        digest = hashlib.sha256(p.read_bytes()).hexdigest()
        if digest in seen:  # one file under several names (wallpaper packages link their sizes to one file)
            duplicates.append(str(p))
            continue
        seen.add(digest)
        try:  # a quick reduced decode: a broken file is skipped before any pair is drawn
            _, (w, h) = decode_image(p, grayscale=True, max_pixels=1)
        except ImageError:
            unreadable.append(str(p))
            continue
        (readable if max(w, h) >= MIN_PHOTO_SIZE[0] and min(w, h) >= MIN_PHOTO_SIZE[1] else small).append(p)
    if not readable:
        raise ImageError(f"none of the {len(photos)} images below {', '.join(map(str, image_dirs))} is a readable "
                         f"photo of at least {MIN_PHOTO_SIZE[0]}x{MIN_PHOTO_SIZE[1]} pixels")
    order = np.random.default_rng([seed, 0x5A3]).permutation(len(readable))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / IMAGES_DIR).mkdir()
        homographies, records, lines = {}, [], []
        cached = (None, None)
        for i in range(num_pairs):
            check_cancelled()
            src = readable[order[i * len(readable) // num_pairs]]
            if cached[0] != src:
                cached = (src, load_photo(src))
            pair = make_capture_pair(cached[1], cfg, np.random.default_rng([seed, i]))
            n0, n1 = pair_names(i)
            for name, key, p in ((n0, "image0", 0), (n1, "image1", 1)):
                quality = pair["record"]["photometric"][p]["jpeg_quality"]
                (tmp / IMAGES_DIR / name).write_bytes(encode_jpeg(pair[key], quality))
            homographies[(n0, n1)] = pair["H_0to1"]
            records.append({"name0": n0, "name1": n1, "photo": str(src), "photo_file": os.path.realpath(src),
                            **pair["record"]})
            lines.append(f"{n0} {n1}")
            if progress:
                progress()
        (tmp / PAIRS_FILE).write_text("\n".join(lines) + "\n")
        write_homographies(tmp / HOMOGRAPHIES_FILE, homographies)
        settings = {"format": FORMAT, "version": FORMAT_VERSION, "seed": seed, "strength": strength,
                    "num_pairs": num_pairs, "images": [str(d) for d in image_dirs], "config": cfg.to_dict(),
                    "photos": [str(p) for p in readable], "unreadable": unreadable, "too_small": [str(p) for p in small],
                    "duplicates": duplicates, "pairs": records}
        (tmp / SETTINGS_FILE).write_text(json.dumps(settings, indent=1) + "\n")
        _finish_dir(tmp, out, overwrite)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return {"pairs": num_pairs, "photos": len(set(r["photo"] for r in records)), "unreadable": unreadable,
            "too_small": [str(p) for p in small], "duplicates": duplicates, "out": str(out)}
