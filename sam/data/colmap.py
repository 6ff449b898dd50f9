"""COLMAP sparse models through pycolmap (the library hloc uses): read text or binary, write text.

Only what scene building needs crosses this boundary: per image its name, camera size, 3x3 intrinsics, 4x4
world -> camera pose and the ids of the 3D points it observes, plus every 3D point's position. pycolmap is
imported lazily: it is needed only to read MegaDepth-layout scenes and to render synthetic ones.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MODEL_FILES = ("cameras", "images", "points3D")


class ColmapError(ValueError):
    """A sparse model that cannot be read."""


@dataclass
class ModelView:
    """One registered image of a sparse model (pose: world -> camera, x_cam = R x_world + t)."""
    name: str
    size: tuple[int, int]      # (width, height) of its camera
    K: np.ndarray              # 3x3 (distortion, if any, is ignored: use undistorted models)
    pose: np.ndarray           # 4x4
    point3D_ids: np.ndarray    # [P] ids of the observed 3D points
    xys: np.ndarray | None = None  # [P, 2] where they are observed, COLMAP pixels (centre of the first: 0.5, 0.5)


def find_model(folder) -> tuple[Path, str] | None:
    """(folder, '.bin' | '.txt') of the model in `folder`, or None."""
    folder = Path(folder)
    for ext in (".bin", ".txt"):
        if all((folder / f"{n}{ext}").is_file() for n in MODEL_FILES):
            return folder, ext
    return None


def read_model(folder) -> tuple[list[ModelView], dict[int, np.ndarray]]:
    """(views sorted by name, {point3D id: xyz}) of the sparse model in `folder` (binary preferred)."""
    import pycolmap

    if find_model(folder) is None:
        raise ColmapError(f"no COLMAP model (cameras/images/points3D .txt or .bin) in {folder}")
    try:
        rec = pycolmap.Reconstruction(str(folder))
    except (ValueError, RuntimeError) as e:  # pycolmap's check failures: keep the first line
        raise ColmapError(f"malformed COLMAP model in {folder}: {str(e).splitlines()[0][:200]}") from e
    views = []
    for image in rec.images.values():
        camera = rec.cameras[image.camera_id]
        pose = np.eye(4)
        pose[:3] = image.cam_from_world().matrix()
        observed = [p for p in image.points2D if p.has_point3D()]
        views.append(ModelView(image.name, (int(camera.width), int(camera.height)),
                               np.asarray(camera.calibration_matrix(), np.float64), pose,
                               np.array([p.point3D_id for p in observed], np.int64),
                               np.array([p.xy for p in observed], np.float64).reshape(-1, 2)))
    points = {int(pid): np.asarray(p.xyz, np.float64) for pid, p in rec.points3D.items()}
    return sorted(views, key=lambda v: v.name), points


def write_model(folder, views: list[ModelView], points: dict[int, np.ndarray]) -> None:
    """A PINHOLE model in COLMAP's text format: one camera per view, each view's `xys` observing its
    `point3D_ids` (ids of `points`). The files replace those in `folder` one by one, each complete."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    for k, v in enumerate(views, start=1):
        K = v.K
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=v.size[0], height=v.size[1],
                                                        params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=k))
        xys = np.zeros((0, 2)) if v.xys is None else np.asarray(v.xys, np.float64)
        image = pycolmap.Image(name=v.name, camera_id=k, image_id=k,
                               points2D=pycolmap.Point2DList([pycolmap.Point2D(xy) for xy in xys]))
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(v.pose[:3, :3]), v.pose[:3, 3])
        rec.add_image_with_trivial_frame(image, pose)
    observations: dict[int, list[tuple[int, int]]] = {}
    for k, v in enumerate(views, start=1):
        for idx, pid in enumerate(v.point3D_ids):
            observations.setdefault(int(pid), []).append((k, idx))
    for pid, xyz in points.items():
        track = pycolmap.Track()
        for image_id, idx in observations.get(int(pid), []):
            track.add_element(image_id, idx)
        point = pycolmap.Point3D()
        point.xyz, point.track = np.asarray(xyz, np.float64), track
        rec.add_point3D_with_id(int(pid), point)  # also links each observation to the point
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".model-") as tmp:
        rec.write_text(tmp)
        for name in sorted(os.listdir(tmp)):  # os.replace on one file system: each file appears complete
            os.replace(Path(tmp) / name, folder / name)
