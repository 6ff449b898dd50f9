"""From a folder of photos to a COLMAP model (`samcli reconstruct IMAGES OUT`), hloc's reconstruction pipeline
with SAM (or a peer) as the matcher, in stages joined by files:

  OUT/pairs.txt          1. pairs (sam.pairs: exhaustive, sequential or retrieval), hloc pairs file
  OUT/features.h5        2. features and matches: sam.match_pairs, the job of `samcli match-pairs` (same functions,
  OUT/matches.h5            same files, resumable from its own commits; on Ray with `ray`)
  OUT/database.db        3. a COLMAP database (pycolmap.Database): cameras and images by pycolmap.import_images
                            (`camera_mode`, focal length from EXIF or 1.2 x the long side), keypoints (+0.5 px:
                            COLMAP's pixel origin is the corner), one match list per unordered pair;
                         4. two-view geometry of every pair by pycolmap.verify_matches (hloc's RANSAC settings);
                            the database appears under its name only once verified
  OUT/sparse/0, 1, ...   5. pycolmap.incremental_mapping: the models, largest first, binary COLMAP files
                            (pycolmap.Reconstruction(OUT/sparse/0) reads the main one)
  OUT/summary.json       registered images, 3D points, mean reprojection error, track length, seconds per stage
  OUT/colmap.log         COLMAP's own log of stages 3-5 (kept off the console)
  OUT/state.json         what each finished stage was made from

Resuming: every stage records a key of its inputs in state.json. A rerun skips a stage whose key is unchanged
and whose output is there, and redoes it and all later stages otherwise; stage 2 always runs and itself skips the
features and matches already committed, so an interrupted run goes on from match_pairs' last commit.

`pose_errors` compares a model with known poses (rendered scenes): after a Sim(3) alignment of the camera
centres (Umeyama, least squares over all registered images) the rotation error of each camera (degrees) and the
distance of its centre from the true one (scene units and % of the true cameras' extent).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from .defaults import DEFAULT_MAX_KEYPOINTS
from .io import hloc
from .io.atomic import write_text_atomic
from .pairs import DEFAULT_NUM_MATCHED, DEFAULT_WINDOW, MODES, list_image_names, make_pairs, write_pairs

CAMERA_MODES = ("auto", "single", "per-folder", "per-image")
MATCHERS = ("sam", "lightglue", "nn-ratio")
STAGES = ("pairs", "matching", "database", "verification", "mapping")
MIN_MODEL_SIZE = 3  # registered images for a model to be kept (COLMAP's default, 10, drops small photo sets)

Log = Callable[[str], None]
Progress = Callable[[str, int, int], None]


# ---------------------------------------------------------------- helpers
def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _file_stamp(path: Path) -> list:
    """(size, mtime) of a file: every commit of sam.io.hloc renames a new file over the old one."""
    st = path.stat()
    return [st.st_size, st.st_mtime_ns]


@contextlib.contextmanager
def colmap_output(log_path: Path):
    """COLMAP's log (glog on stderr, progress lines on stdout) appended to `log_path` instead of the console: the
    process's file descriptors 1 and 2 point at the log for the duration, Python's sys.stdout / sys.stderr are
    kept on the console."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = []
    with open(log_path, "ab") as log:
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:
                    continue
                os.dup2(log.fileno(), fd)
            # Python's own streams keep writing where they wrote before (a copy of the saved descriptor)
            with _python_streams_on(saved):
                yield
        finally:
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)


@contextlib.contextmanager
def _python_streams_on(saved: list):
    """sys.stdout / sys.stderr, when they write to fd 1 / 2, replaced by streams on the saved copies."""
    replaced = []
    for name, fd in (("stdout", 1), ("stderr", 2)):
        stream = getattr(sys, name)
        copy = dict(saved).get(fd)
        try:
            uses_fd = copy is not None and stream.fileno() == fd
        except (AttributeError, OSError, ValueError):
            uses_fd = False  # pytest / CliRunner capture: not on the descriptor, nothing to do
        if uses_fd:
            stream.flush()
            new = open(os.dup(copy), "w", buffering=1, encoding=getattr(stream, "encoding", None) or "utf-8",
                       errors="replace", closefd=True)
            replaced.append((name, stream, new))
            setattr(sys, name, new)
    try:
        yield
    finally:
        for name, stream, new in replaced:
            new.flush()
            setattr(sys, name, stream)
            new.close()


def _pycolmap():
    import pycolmap

    return pycolmap


# ---------------------------------------------------------------- stage 3 and 4: database
def camera_mode_enum(mode: str):
    pycolmap = _pycolmap()
    if mode not in CAMERA_MODES:
        raise ValueError(f"unknown camera mode '{mode}': choose one of {', '.join(CAMERA_MODES)}")
    return getattr(pycolmap.CameraMode, mode.upper().replace("-", "_"))


def build_database(db_path: Path, image_dir: Path, names: list[str], pairs: list[tuple[str, str]],
                   features_path: Path, matches_path: Path, camera_mode: str = "auto") -> dict:
    """A new COLMAP database at `db_path` (hloc's import: images, keypoints + 0.5, one match list per unordered
    pair). Returns counts."""
    pycolmap = _pycolmap()
    if db_path.exists():
        db_path.unlink()
    pycolmap.Database.open(str(db_path)).close()  # a new, empty database (import_images needs the file)
    pycolmap.import_images(str(db_path), str(image_dir), camera_mode_enum(camera_mode), image_names=list(names),
                           options=pycolmap.ImageReaderOptions())
    db = pycolmap.Database.open(str(db_path))
    try:
        images = {image.name: image for image in db.read_all_images()}
        ids = {name: image.image_id for name, image in images.items()}
        missing = [n for n in names if n not in ids]
        if missing:
            raise ValueError(f"COLMAP did not import {len(missing)} image(s), e.g. {missing[0]} (see colmap.log)")
        keypoints = 0
        counts = {}
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        with hloc.open_h5(features_path) as f:
            for n in names:
                arrays = hloc.read_feature_arrays(f, n)  # the file's pixels: the frame COLMAP reads
                camera = cameras[images[n].camera_id]
                if (camera.width, camera.height) != tuple(arrays["image_size"]):
                    w, h = arrays["image_size"]
                    raise ValueError(f"{n}: COLMAP reads a {camera.width}x{camera.height} image but {features_path.name} "
                                     f"holds keypoints of a {w}x{h} one (written by a tool that turned it by its EXIF "
                                     "orientation?)")
                kp = arrays["keypoints"].astype(np.float64) + 0.5
                db.write_keypoints(ids[n], kp.astype(np.float32))
                counts[n] = len(kp)
                keypoints += len(kp)
        written, matches = set(), 0
        with hloc.open_h5(matches_path) as f:
            for n0, n1 in pairs:
                if n0 == n1 or frozenset((n0, n1)) in written:
                    continue
                m0, _ = hloc.read_matches(f, n0, n1, counts[n0])
                idx = np.nonzero(m0 >= 0)[0]
                db.write_matches(ids[n0], ids[n1], np.stack([idx, m0[idx]], 1).astype(np.uint32))
                written.add(frozenset((n0, n1)))
                matches += len(idx)
    finally:
        db.close()
    return {"images": len(ids), "keypoints": keypoints, "pairs": len(written), "matches": matches}


def verify(db_path: Path, pairs_path: Path, seed: int = 0) -> dict:
    """pycolmap.verify_matches with hloc's RANSAC settings (20,000 trials at most, inlier ratio 0.1)."""
    pycolmap = _pycolmap()
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.max_num_trials = 20000
    options.ransac.min_inlier_ratio = 0.1
    options.ransac.random_seed = seed
    pycolmap.verify_matches(str(db_path), str(pairs_path), options=options)
    db = pycolmap.Database.open(str(db_path))
    try:  # every pair gets a row; verified: those with a geometry and its inliers
        _, geometries = db.read_two_view_geometries()
        inliers = [len(g.inlier_matches) for g in geometries]
        return {"verified_pairs": sum(n > 0 for n in inliers), "inlier_matches": int(sum(inliers))}
    finally:
        db.close()


# ---------------------------------------------------------------- stage 5: mapping
def mapper_options(seed: int = 0, min_model_size: int = MIN_MODEL_SIZE):
    pycolmap = _pycolmap()
    options = pycolmap.IncrementalPipelineOptions()
    options.min_model_size = min_model_size
    options.random_seed = seed
    return options


def run_mapping(db_path: Path, image_dir: Path, sparse_dir: Path, total: int, seed: int = 0,
                min_model_size: int = MIN_MODEL_SIZE, progress: Progress | None = None) -> list:
    """pycolmap.incremental_mapping; the models, largest first, written to sparse_dir/0, 1, ... (replacing what
    was there only once mapping finished). Returns the reconstructions in that order."""
    pycolmap = _pycolmap()
    pycolmap.set_random_seed(seed)
    sparse_dir.parent.mkdir(parents=True, exist_ok=True)
    registered = [0]

    def next_image():
        registered[0] += 1
        if progress:
            progress("mapping", min(registered[0] + 1, total), total)  # +1: the initial pair registers two

    with tempfile.TemporaryDirectory(dir=sparse_dir.parent, prefix=".mapping-") as tmp:
        models = pycolmap.incremental_mapping(str(db_path), str(image_dir), str(Path(tmp) / "colmap"),
                                              options=mapper_options(seed, min_model_size),
                                              next_image_callback=next_image)
        recs = sorted(models.values(), key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
        if progress:
            progress("mapping", recs[0].num_reg_images() if recs else 0, total)
        staged = Path(tmp) / "sparse"
        for k, rec in enumerate(recs):
            (staged / str(k)).mkdir(parents=True)
            rec.write_binary(str(staged / str(k)))
        staged.mkdir(exist_ok=True)
        if sparse_dir.exists():
            shutil.rmtree(sparse_dir)
        os.replace(staged, sparse_dir)
    return recs


def model_summary(rec, names: list[str]) -> dict:
    registered = sorted(img.name for img in rec.images.values() if img.has_pose)
    return {"registered_images": len(registered), "images": len(names), "points3D": int(rec.num_points3D()),
            "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "mean_track_length": float(rec.compute_mean_track_length()),
            "mean_observations_per_image": float(rec.compute_mean_observations_per_reg_image()),
            "cameras": int(rec.num_cameras()),
            "unregistered": [n for n in names if n not in set(registered)]}


# ---------------------------------------------------------------- the job
def _load_state(path: Path) -> dict:
    try:
        state = json.loads(path.read_text())
        return state if isinstance(state, dict) else {}
    except (OSError, ValueError):
        return {}


def reconstruct(image_dir, out, *, pairs_mode: str = "exhaustive", window: int = DEFAULT_WINDOW,
                loop_closures: int = 0, num_matched: int = DEFAULT_NUM_MATCHED, matcher: str = "sam",
                weights=None, features: str | None = None, max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
                resize: int | None = None, threshold: float | None = None, batch_size: int | None = None,
                camera_mode: str = "auto", device: str = "cpu", dtype: str | None = None,
                ray: str | None = None, ray_workers: int | None = None, ray_threads: int = 1, seed: int = 0,
                min_model_size: int = MIN_MODEL_SIZE, log: Log | None = None,
                progress: Progress | None = None) -> dict:
    """Run (or resume) the pipeline of the module docstring; returns the summary written to OUT/summary.json.
    Bad input (no images, an unreadable folder, an unknown mode, matcher or camera mode) raises a one-line
    error before anything is written."""
    from .match_pairs import match_pairs

    log = log or (lambda message: None)
    progress = progress or (lambda stage, done, total: None)
    image_dir, out = Path(image_dir), Path(out)
    if pairs_mode not in MODES:
        raise ValueError(f"unknown pairs mode '{pairs_mode}': choose one of {', '.join(MODES)}")
    if matcher not in MATCHERS:
        raise ValueError(f"unknown matcher '{matcher}': choose one of {', '.join(MATCHERS)}")
    camera_mode_enum(camera_mode)
    if min_model_size < 1:
        raise ValueError(f"--min-model-size must be at least 1, not {min_model_size}")
    if ray is not None:
        from .distributed import require_ray

        require_ray()
    names = list_image_names(image_dir)
    if len(names) < 2:
        raise ValueError(f"{image_dir} holds {len(names)} image: a reconstruction needs at least 2")
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"output {out} is a file: give a folder")
    out.mkdir(parents=True, exist_ok=True)
    paths = {"pairs": out / "pairs.txt", "features": out / "features.h5", "matches": out / "matches.h5",
             "database": out / "database.db", "sparse": out / "sparse", "summary": out / "summary.json",
             "state": out / "state.json", "colmap_log": out / "colmap.log"}
    state = _load_state(paths["state"])
    done = state.setdefault("stages", {})
    seconds: dict = {}
    redo = False  # once a stage is redone, every later one is

    def finish(stage: str, key: str, t0: float, info: dict | None = None, secs: float | None = None):
        seconds[stage] = round(time.perf_counter() - t0 if secs is None else secs, 3)
        done[stage] = {"key": key, "seconds": seconds[stage], **(info or {})}
        write_text_atomic(paths["state"], json.dumps(state, indent=1) + "\n")

    def skip(stage: str, key: str, exists: bool) -> bool:
        nonlocal redo
        if not redo and exists and done.get(stage, {}).get("key") == key:
            seconds[stage] = 0.0
            return True
        redo = True
        return False

    # 1. pairs
    t = time.perf_counter()
    key = _key("pairs", pairs_mode, window, loop_closures, num_matched, names)
    if skip("pairs", key, paths["pairs"].is_file()):
        pairs = hloc.read_pairs(paths["pairs"])
        log(f"pairs: {len(pairs)} ({pairs_mode}) already in {paths['pairs']}")
    else:
        log(f"pairs: {pairs_mode} over {len(names)} images")
        _, pairs = make_pairs(image_dir, pairs_mode, window, loop_closures, num_matched, names=names, progress=progress)
        if not pairs:
            raise ValueError(f"{pairs_mode} pairs of {len(names)} images: none (raise --window or --num-matched)")
        write_pairs(paths["pairs"], pairs)
        finish("pairs", key, t, {"pairs": len(pairs)})
        log(f"pairs: {len(pairs)} -> {paths['pairs']} ({seconds['pairs']:.1f} s)")
    pairs_key = key

    # 2. features and matches (always run: match_pairs skips what is committed)
    t = time.perf_counter()
    log(f"features and matches: {matcher}" + (f" on Ray ({ray})" if ray else ""))
    report = match_pairs(paths["pairs"], image_dir, paths["features"], paths["matches"], weights=weights,
                         max_keypoints=max_keypoints, batch_size=batch_size, resize=resize, threshold=threshold,
                         matcher_name=matcher, features=features, device=device, dtype=dtype, progress=progress,
                         ray=ray, ray_workers=ray_workers, ray_threads=ray_threads)
    key = _key("matching", pairs_key, _file_stamp(paths["features"]), _file_stamp(paths["matches"]))
    if done.get("matching", {}).get("key") == key and not redo:  # nothing new: keep the record of the run that made them
        seconds["matching"] = round(time.perf_counter() - t, 3)
    else:
        redo = True
        finish("matching", key, t, {"extracted": report.extracted, "matched": report.matched,
                                    "inverted": report.inverted, "skipped": report.skipped,
                                    "seconds_by_step": {k: round(v, 3) for k, v in report.seconds.items()}})
    log(f"features and matches: {report.extracted} images extracted ({report.reused_features} reused), "
        f"{report.matched} pairs matched ({report.skipped} already there) ({seconds['matching']:.1f} s)")

    # 3-4. database and two-view geometry (the database is moved into place once verified)
    t = time.perf_counter()
    db_key = _key("database", key, camera_mode)
    verify_key = _key("verification", db_key, seed)
    if skip("database", db_key, paths["database"].is_file()) and skip("verification", verify_key, True):
        log(f"database: already in {paths['database']}")
    else:
        redo = True
        tmp_db = out / ".database.db.tmp"
        with colmap_output(paths["colmap_log"]):
            counts = build_database(tmp_db, image_dir, names, pairs, paths["features"], paths["matches"], camera_mode)
        seconds_db = time.perf_counter() - t
        log(f"database: {counts['images']} images, {counts['keypoints']} keypoints, {counts['pairs']} pairs, "
            f"{counts['matches']} matches ({seconds_db:.1f} s)")
        t2 = time.perf_counter()
        with colmap_output(paths["colmap_log"]):
            verified = verify(tmp_db, paths["pairs"], seed)
        os.replace(tmp_db, paths["database"])
        finish("database", db_key, t, counts, secs=seconds_db)
        finish("verification", verify_key, t2, verified)
        log(f"two-view geometry: {verified['verified_pairs']} verified pairs, {verified['inlier_matches']} inlier "
            f"matches ({seconds['verification']:.1f} s)")

    # 5. mapping
    t = time.perf_counter()
    key = _key("mapping", verify_key, seed, min_model_size)
    main_model = paths["sparse"] / "0"
    pycolmap = _pycolmap()
    if skip("mapping", key, (paths["sparse"] / "0" / "images.bin").is_file() or done.get("mapping", {}).get("models") == 0):
        recs = [pycolmap.Reconstruction(str(p)) for p in sorted(paths["sparse"].iterdir(), key=lambda p: int(p.name))
                if p.name.isdigit()] if paths["sparse"].is_dir() else []
        log(f"mapping: already in {paths['sparse']}")
    else:
        log("mapping: incremental")
        with colmap_output(paths["colmap_log"]):
            recs = run_mapping(paths["database"], image_dir, paths["sparse"], len(names), seed, min_model_size, progress)
        finish("mapping", key, t, {"models": len(recs)})
        log(f"mapping: {len(recs)} model(s) ({seconds['mapping']:.1f} s)")

    summary = {"images": len(names), "pairs": len(pairs), "pairs_mode": pairs_mode, "matcher": matcher,
               "features": hloc.root_attrs(paths["features"]).get("sam_extractor"),
               "camera_mode": camera_mode, "models": len(recs),
               "model": model_summary(recs[0], names) if recs else None,
               "other_models": [model_summary(r, names)["registered_images"] for r in recs[1:]],
               "verified_pairs": done.get("verification", {}).get("verified_pairs"),
               "seconds": {s: seconds.get(s, 0.0) for s in STAGES},  # this run's (a skipped stage: 0)
               "seconds_total": round(sum(seconds.values()), 3),
               # what each stage's output took when it was made (a resumed stage: its last run)
               "seconds_made": {s: done.get(s, {}).get("seconds") for s in STAGES},
               "ray": ray, "ray_workers": ray_workers if ray else None,
               "paths": {k: str(v) for k, v in paths.items() if k not in ("state",)}}
    if recs:
        summary["paths"]["model"] = str(main_model)
    write_text_atomic(paths["summary"], json.dumps(summary, indent=1) + "\n")
    return summary


# ---------------------------------------------------------------- poses against the truth
def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum |s R src_i + t - dst_i|^2 (Umeyama 1991); src, dst [n, 3], n >= 3."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var = (xs ** 2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var) if var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle of Ra^T Rb in degrees (atan2 form: exact near 0, where arccos of the trace is not)."""
    D = Ra.T @ Rb
    sin = np.linalg.norm([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / 2
    return float(np.degrees(np.arctan2(sin, (np.trace(D) - 1) / 2)))


def pose_errors(rec, true_poses: dict[str, np.ndarray]) -> dict:
    """Rotation / centre errors of the registered images of `rec` (pycolmap.Reconstruction) against
    `true_poses` (name -> 4x4 world -> camera) after a Sim(3) alignment of the camera centres (Umeyama)."""
    est = {}
    for img in rec.images.values():
        if img.has_pose and img.name in true_poses:
            est[img.name] = np.asarray(img.cam_from_world().matrix(), np.float64)
    names = sorted(est)
    out = {"registered": len(names), "images": len(true_poses)}
    if len(names) < 3:
        return {**out, "rotation_deg": None, "translation": None}
    centre = lambda T: -T[:3, :3].T @ T[:3, 3]  # noqa: E731
    c_est = np.stack([centre(est[n]) for n in names])
    c_true = np.stack([centre(true_poses[n]) for n in names])
    s, R, t = umeyama(c_est, c_true)
    rot, trans = [], []
    for k, n in enumerate(names):
        # world_true = s R world_est + t: the camera's rotation world_true -> cam is R_est R^T
        rot.append(rotation_angle_deg(est[n][:3, :3] @ R.T, true_poses[n][:3, :3]))
        trans.append(float(np.linalg.norm(s * R @ c_est[k] + t - c_true[k])))
    all_true = np.stack([centre(T) for T in true_poses.values()])
    extent = float(np.linalg.norm(all_true.max(0) - all_true.min(0)))
    trans = np.array(trans)
    return {**out, "rotation_deg": {"median": float(np.median(rot)), "max": float(np.max(rot))},
            "translation": {"median": float(np.median(trans)), "max": float(trans.max()),
                            "median_pct_extent": float(100 * np.median(trans) / extent) if extent > 0 else None,
                            "max_pct_extent": float(100 * trans.max() / extent) if extent > 0 else None},
            "per_image": {n: {"rotation_deg": r, "translation": float(d)} for n, r, d in zip(names, rot, trans)}}
