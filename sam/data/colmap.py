"""Reading COLMAP sparse models (text or binary; no pycolmap needed) and writing the text format.

A model is three dicts, as COLMAP's own `read_write_model.py` has them:
cameras {id: Camera}, images {id: Image}, points3D {id: Point3D}.
Image.qvec/tvec are world -> camera (x_cam = R(qvec) x_world + tvec).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# model name -> (id, number of params); only the focal / principal point are used here.
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": (0, 3), "PINHOLE": (1, 4), "SIMPLE_RADIAL": (2, 4), "RADIAL": (3, 5), "OPENCV": (4, 8),
    "OPENCV_FISHEYE": (5, 8), "FULL_OPENCV": (6, 12), "FOV": (7, 5), "SIMPLE_RADIAL_FISHEYE": (8, 4),
    "RADIAL_FISHEYE": (9, 5), "THIN_PRISM_FISHEYE": (10, 12),
}
CAMERA_MODEL_NAMES = {v[0]: k for k, v in CAMERA_MODELS.items()}
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
SINGLE_FOCAL_MODELS = ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE")


class ColmapError(ValueError):
    """A sparse model that cannot be read."""


@dataclass
class Camera:
    id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    def K(self) -> np.ndarray:
        """3x3 intrinsics (distortion, if any, is ignored: use undistorted models)."""
        p = self.params
        if self.model in SINGLE_FOCAL_MODELS:
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        else:
            fx, fy, cx, cy = p[0], p[1], p[2], p[3]
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


@dataclass
class Image:
    id: int
    qvec: np.ndarray          # (w, x, y, z)
    tvec: np.ndarray
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point3D_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def R(self) -> np.ndarray:
        return qvec_to_rotmat(self.qvec)

    def pose(self) -> np.ndarray:
        """4x4 world -> camera."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R(), self.tvec
        return T


@dataclass
class Point3D:
    id: int
    xyz: np.ndarray
    image_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def qvec_to_rotmat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * w * z, 2 * z * x + 2 * w * y],
        [2 * x * y + 2 * w * z, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * w * x],
        [2 * z * x - 2 * w * y, 2 * y * z + 2 * w * x, 1 - 2 * x * x - 2 * y * y]])


def rotmat_to_qvec(R) -> np.ndarray:
    """(w, x, y, z) with w >= 0 (COLMAP's own eigenvector method)."""
    Rxx, Ryx, Rzx, Rxy, Ryy, Rzy, Rxz, Ryz, Rzz = np.asarray(R, np.float64).flat
    K = np.array([[Rxx - Ryy - Rzz, 0, 0, 0], [Ryx + Rxy, Ryy - Rxx - Rzz, 0, 0],
                  [Rzx + Rxz, Rzy + Ryz, Rzz - Rxx - Ryy, 0], [Ryz - Rzy, Rzx - Rxz, Rxy - Ryx, Rxx + Ryy + Rzz]]) / 3.0
    vals, vecs = np.linalg.eigh(K)
    q = vecs[[3, 0, 1, 2], np.argmax(vals)]
    return -q if q[0] < 0 else q


# ---------------------------------------------------------------- text
def _data_lines(path: Path):
    """Lines of a COLMAP text file without comments; blank lines kept (an image may have no 2D points)."""
    with open(path, encoding="utf-8") as f:
        return [line.rstrip("\n") for line in f if not line.startswith("#")]


def read_cameras_text(path) -> dict:
    cams = {}
    for line in _data_lines(Path(path)):
        e = line.split()
        if not e:
            continue
        cams[int(e[0])] = Camera(int(e[0]), e[1], int(e[2]), int(e[3]), np.array(e[4:], np.float64))
    return cams


def read_images_text(path) -> dict:
    lines = _data_lines(Path(path))
    while lines and not lines[-1].strip():  # trailing newline(s)
        lines.pop()
    images, i = {}, 0
    while i < len(lines):
        e = lines[i].split()
        if not e:
            i += 1
            continue
        obs = lines[i + 1].split() if i + 1 < len(lines) else []
        xys = np.array(obs, np.float64).reshape(-1, 3) if obs else np.zeros((0, 3))
        images[int(e[0])] = Image(int(e[0]), np.array(e[1:5], np.float64), np.array(e[5:8], np.float64), int(e[8]),
                                  " ".join(e[9:]), xys[:, :2], xys[:, 2].astype(np.int64))
        i += 2
    return images


def read_points3D_text(path) -> dict:
    points = {}
    for line in _data_lines(Path(path)):
        e = line.split()
        if not e:
            continue
        track = np.array(e[8:], np.int64).reshape(-1, 2)
        points[int(e[0])] = Point3D(int(e[0]), np.array(e[1:4], np.float64), track[:, 0])
    return points


# ---------------------------------------------------------------- binary
def _read(f, fmt: str):
    size = struct.calcsize("<" + fmt)
    data = f.read(size)
    if len(data) != size:
        raise ColmapError(f"truncated COLMAP binary file: {f.name}")
    return struct.unpack("<" + fmt, data)


def read_cameras_binary(path) -> dict:
    cams = {}
    with open(path, "rb") as f:
        for _ in range(_read(f, "Q")[0]):
            cid, model_id, w, h = _read(f, "iiQQ")
            if model_id not in CAMERA_MODEL_NAMES:
                raise ColmapError(f"unknown camera model id {model_id} in {path}")
            name = CAMERA_MODEL_NAMES[model_id]
            cams[cid] = Camera(cid, name, w, h, np.array(_read(f, "d" * CAMERA_MODELS[name][1])))
    return cams


def read_images_binary(path) -> dict:
    images = {}
    with open(path, "rb") as f:
        for _ in range(_read(f, "Q")[0]):
            props = _read(f, "idddddddi")
            name = b""
            while (c := f.read(1)) != b"\x00":
                if not c:
                    raise ColmapError(f"truncated COLMAP binary file: {path}")
                name += c
            n = _read(f, "Q")[0]
            obs = np.array(_read(f, "ddq" * n), dtype=np.float64).reshape(-1, 3) if n else np.zeros((0, 3))
            images[props[0]] = Image(props[0], np.array(props[1:5]), np.array(props[5:8]), props[8], name.decode("utf-8"),
                                     obs[:, :2], obs[:, 2].astype(np.int64))
    return images


def read_points3D_binary(path) -> dict:
    points = {}
    with open(path, "rb") as f:
        for _ in range(_read(f, "Q")[0]):
            props = _read(f, "QdddBBBd")
            n = _read(f, "Q")[0]
            track = np.array(_read(f, "ii" * n), np.int64).reshape(-1, 2)
            points[props[0]] = Point3D(props[0], np.array(props[1:4]), track[:, 0])
    return points


def find_model(folder) -> tuple[Path, str] | None:
    """(folder, '.txt' | '.bin') of the model in `folder`, or None."""
    folder = Path(folder)
    for ext in (".bin", ".txt"):
        if all((folder / f"{n}{ext}").is_file() for n in ("cameras", "images", "points3D")):
            return folder, ext
    return None


def read_model(folder) -> tuple[dict, dict, dict]:
    """(cameras, images, points3D) of the sparse model in `folder` (binary preferred)."""
    found = find_model(folder)
    if found is None:
        raise ColmapError(f"no COLMAP model (cameras/images/points3D .txt or .bin) in {folder}")
    folder, ext = found
    try:
        if ext == ".bin":
            return (read_cameras_binary(folder / "cameras.bin"), read_images_binary(folder / "images.bin"),
                    read_points3D_binary(folder / "points3D.bin"))
        return (read_cameras_text(folder / "cameras.txt"), read_images_text(folder / "images.txt"),
                read_points3D_text(folder / "points3D.txt"))
    except (ValueError, IndexError, UnicodeDecodeError, struct.error) as e:
        if isinstance(e, ColmapError):
            raise
        raise ColmapError(f"malformed COLMAP model in {folder}: {e}") from e


def write_model_text(folder, cameras: dict, images: dict, points3D: dict) -> None:
    """The text format (cameras.txt, images.txt, points3D.txt), each file written atomically."""
    from ..io.atomic import write_text_atomic

    folder = Path(folder)
    cam_lines = ["# Camera list: CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    cam_lines += [f"{c.id} {c.model} {c.width} {c.height} " + " ".join(f"{p:.10g}" for p in c.params)
                  for c in cameras.values()]
    # POINT2D_IDX of every observation, for the tracks of points3D.txt
    where = {}
    img_lines = ["# Image list: IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME / POINTS2D[] as (X, Y, POINT3D_ID)"]
    for im in images.values():
        img_lines.append(f"{im.id} " + " ".join(f"{v:.12g}" for v in (*im.qvec, *im.tvec)) + f" {im.camera_id} {im.name}")
        img_lines.append(" ".join(f"{x:.4f} {y:.4f} {int(p)}" for (x, y), p in zip(im.xys, im.point3D_ids)))
        for k, p in enumerate(im.point3D_ids):
            where.setdefault(int(p), []).append((im.id, k))
    pt_lines = ["# 3D point list: POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for p in points3D.values():
        track = " ".join(f"{i} {k}" for i, k in where.get(p.id, []))
        pt_lines.append(f"{p.id} {p.xyz[0]:.8g} {p.xyz[1]:.8g} {p.xyz[2]:.8g} 128 128 128 0 {track}")
    write_text_atomic(folder / "cameras.txt", "\n".join(cam_lines) + "\n")
    write_text_atomic(folder / "images.txt", "\n".join(img_lines) + "\n")
    write_text_atomic(folder / "points3D.txt", "\n".join(pt_lines) + "\n")
