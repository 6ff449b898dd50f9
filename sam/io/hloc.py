"""hloc file formats (DESIGN.md "Interoperability"): pairs files, features.h5, matches.h5.

features.h5: one group per image name (names may contain '/': nested groups, as h5py paths) with
    keypoints (N, 2) float32, original-image pixels · descriptors (D, N) float32 · scores (N,) float32 ·
    image_size (2,) int (W, H); for SIFT also scales (N,) float32, the keypoint size in pixels, and oris (N,) float32,
    the orientation in radians (the names of hloc's DoG features). Pixels are those the file stores, the frame
    COLMAP reads; an image with an EXIF orientation (sam.io.exif) other than 1 was extracted upright, and its
    group also holds exif_orientation () int: `read_feature_arrays(..., upright=True)` gives the upright frame.
matches.h5: one group per pair, `pair_name(name0, name1)` = name0 with '/' -> '-', '/', name1 with '/' -> '-',
    with matches0 (N0,) int32 (index into image 1's keypoints, -1 unmatched) · matching_scores0 (N0,) float32.

Writing is copy-on-write (`H5Committer`): new groups are buffered in memory and a commit copies the current
file to a temporary one, adds the groups there, fsyncs it and renames it over the original. A kill -9 at any
moment therefore leaves either the previous complete file or the new complete one (plus a stale temporary
file, removed by the next run), never a half-written group; a run resumes from the last commit.
"""
from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import exif
from .atomic import atomic_output

REQUIRED_FEATURES = ("keypoints", "descriptors", "scores", "image_size")
REQUIRED_MATCHES = ("matches0", "matching_scores0")
# optional: SIFT's keypoint size and orientation; sam.features.base.SHAPE_FIELDS (file formats sit below the features
# layer and do not import it, tests/test_layers.py)
SHAPE_FEATURES = ("scales", "oris")


class H5FormatError(ValueError):
    """An h5 file that cannot be read or does not follow the hloc layout."""


# ---------------------------------------------------------------- names and pairs files
def pair_name(name0: str, name1: str) -> str:
    """hloc's key of a pair in matches.h5 (hloc.utils.io.names_to_pair)."""
    return "/".join((name0.replace("/", "-"), name1.replace("/", "-")))


def check_image_name(name: str) -> str:
    """An image name usable as an h5 path: relative, '/'-separated, no empty, '.' or '..' component."""
    parts = name.split("/")
    if not name or name.startswith("/") or any(p in ("", ".", "..") for p in parts) or "\\" in name:
        raise ValueError(f"bad image name '{name}': use a relative path below the image folder, with '/' separators")
    return name


def parse_pairs(text: str, source: str = "pairs file") -> list[tuple[str, str]]:
    """(name0, name1) per non-blank line; '#' starts a comment; extra columns are ignored. ValueError for a
    line with one name, a bad name or no pairs at all. Exact duplicates are dropped (order kept)."""
    pairs, seen = [], set()
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cols = line.split()
        if len(cols) < 2:
            raise ValueError(f"{source} line {lineno}: expected 'name0 name1', got '{line}'")
        pair = (check_image_name(cols[0]), check_image_name(cols[1]))
        if pair not in seen:
            seen.add(pair)
            pairs.append(pair)
    if not pairs:
        raise ValueError(f"{source} holds no pairs (one 'name0 name1' per line)")
    keys = {}
    for n0, n1 in pairs:
        other = keys.setdefault(pair_name(n0, n1), (n0, n1))
        if other != (n0, n1):
            raise ValueError(f"{source}: pairs {other[0]} {other[1]} and {n0} {n1} map to the same matches.h5 key "
                             f"'{pair_name(n0, n1)}' (hloc replaces '/' by '-')")
    return pairs


def read_pairs(path) -> list[tuple[str, str]]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pairs file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"pairs file {path} is not UTF-8 text") from e
    return parse_pairs(text, str(path))


# ---------------------------------------------------------------- opening files
def open_h5(path, mode: str = "r"):
    """h5py.File, with H5FormatError (one line) for files that are truncated or not HDF5."""
    import h5py

    try:
        return h5py.File(str(path), mode)
    except (OSError, ValueError) as e:
        raise H5FormatError(f"{path} is not a readable HDF5 file (truncated or foreign?): delete it or choose another "
                            f"path ({str(e).splitlines()[0] if str(e) else e.__class__.__name__})") from e


def _get(f, name: str):
    """The group at `name` or None (also None when a dataset or nothing is there)."""
    import h5py

    try:
        obj = f.get(name)
    except (KeyError, ValueError, OSError):
        return None
    return obj if isinstance(obj, h5py.Group) else None


def root_attrs(path) -> dict:
    if not Path(path).exists():
        return {}
    with open_h5(path) as f:
        return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}


# Attributes added after files were written: a file without one holds what it then always was.
ATTRIBUTE_DEFAULTS = {"sam_pair_order": "forward", "sam_detection_threshold": "default"}


def check_provenance(path, wanted: dict, what: str = "predictions", foreign_ok: bool = False) -> None:
    """ValueError unless the root attributes of the existing h5 `path` equal `wanted` (compared as text). A missing
    key differs (but for ATTRIBUTE_DEFAULTS), except with `foreign_ok` (files without our attributes, e.g. written by
    hloc, are accepted): an evaluation's predictions are reused only by the run that made them, match-pairs extends
    hloc's own files. A path with no file yet passes."""
    if not Path(path).exists():
        return
    own = root_attrs(path)
    # the defaults are of our own files from before an attribute existed, not of foreign ones
    have = {**ATTRIBUTE_DEFAULTS, **own} if any(k.startswith("sam_") for k in own) else own
    diff = [k for k in wanted if (k in have or not foreign_ok) and str(have.get(k)) != str(wanted[k])]
    if diff:
        theirs = ", ".join(f"{k.removeprefix('sam_')}={have.get(k, '(none)')}" for k in diff)
        ours = ", ".join(f"{k.removeprefix('sam_')}={wanted[k]}" for k in diff)
        raise ValueError(f"{path} holds {what} of another run ({theirs}; this run: {ours}): "
                         "choose another path or delete it")


def check_predictions(path, wanted: dict) -> None:
    """An evaluation's predictions file: every one of `wanted`'s attributes must match (check_provenance)."""
    check_provenance(path, wanted, "predictions")


# ---------------------------------------------------------------- features.h5
def features_to_datasets(feats, orientation: int = 1) -> dict:
    """hloc datasets of one image (sam.features.Features or anything with its fields): descriptors stored (D, N).
    `orientation`: the image's EXIF orientation; `feats` are of the upright image and are stored in the file's
    pixels (keypoints, image_size, oris), with exif_orientation."""
    keypoints = np.asarray(feats.keypoints, np.float32).reshape(-1, 2)
    size = tuple(int(v) for v in feats.image_size)
    stored = exif.stored_size(size, orientation)
    out = {"keypoints": np.ascontiguousarray(exif.to_stored(keypoints, orientation, stored), np.float32),
           "descriptors": np.ascontiguousarray(np.asarray(feats.descriptors, np.float32).T),
           "scores": np.asarray(feats.scores, np.float32).reshape(-1),
           "image_size": np.asarray(stored, np.int64).reshape(2)}
    for key in SHAPE_FEATURES:
        if getattr(feats, key, None) is not None:
            out[key] = np.asarray(getattr(feats, key), np.float32).reshape(-1)
    if orientation != 1:
        if "oris" in out:
            out["oris"] = exif.angles_to_stored(out["oris"], orientation)
        out["exif_orientation"] = np.int64(orientation)
    return out


def feature_group_status(f, name: str) -> tuple[bool, int | None, int | None]:
    """(valid, N, D) of the features of `name` in an open features.h5: valid when all four datasets are there
    with consistent shapes (keypoints (N,2), descriptors (D,N), scores (N,), image_size (2,))."""
    g = _get(f, name)
    if g is None or any(k not in g for k in REQUIRED_FEATURES):
        return False, None, None
    try:
        kp, desc, sc, size = (g[k].shape for k in REQUIRED_FEATURES)
    except (AttributeError, OSError, KeyError):
        return False, None, None
    if len(kp) != 2 or kp[1] != 2 or len(desc) != 2 or desc[1] != kp[0] or sc != (kp[0],) or size != (2,):
        return False, None, None
    return True, int(kp[0]), int(desc[0])


def read_feature_arrays(f, name: str, upright: bool = False) -> dict:
    """The fields of sam.features.Features for `name` from an open features.h5 (descriptors back to [N, D],
    float32): `Features(**read_feature_arrays(f, name))`. In the file's pixels, or with `upright` in those of the
    upright image the features were extracted from (what a matcher is given)."""
    valid, _, _ = feature_group_status(f, name)
    if not valid:
        raise H5FormatError(f"features of '{name}' in {f.filename} are missing or incomplete")
    g = f[name]
    size = np.asarray(g["image_size"][()]).reshape(2)
    out = {"keypoints": np.asarray(g["keypoints"][()], np.float32), "scores": np.asarray(g["scores"][()], np.float32),
           "descriptors": np.ascontiguousarray(np.asarray(g["descriptors"][()], np.float32).T),
           "image_size": (int(size[0]), int(size[1]))}
    if all(k in g for k in SHAPE_FEATURES):
        shape = {k: np.asarray(g[k][()], np.float32).reshape(-1) for k in SHAPE_FEATURES}
        if any(len(v) != len(out["keypoints"]) for v in shape.values()):
            raise H5FormatError(f"scales / oris of '{name}' in {f.filename} do not have one value per keypoint")
        out.update(shape)
    orientation = int(g["exif_orientation"][()]) if "exif_orientation" in g else 1
    if upright and orientation != 1:
        if orientation not in exif.ORIENTATIONS:
            raise H5FormatError(f"exif_orientation of '{name}' in {f.filename} is {orientation}, not one of 1-8")
        out["keypoints"] = exif.to_upright(out["keypoints"], orientation, out["image_size"])
        out["image_size"] = exif.upright_size(out["image_size"], orientation)
        if "oris" in out:
            out["oris"] = exif.angles_to_upright(out["oris"], orientation)
    return out


# ---------------------------------------------------------------- matches.h5
def matches_to_datasets(matches0: np.ndarray, scores0: np.ndarray) -> dict:
    return {"matches0": np.asarray(matches0, np.int32).reshape(-1), "matching_scores0": np.asarray(scores0, np.float32).reshape(-1)}


def match_group_valid(f, key: str, n0: int, n1: int) -> bool:
    """True when `key` holds matches0 / matching_scores0 of length n0 with indices in [-1, n1)."""
    g = _get(f, key)
    if g is None or any(k not in g for k in REQUIRED_MATCHES):
        return False
    try:
        m0, s0 = g["matches0"][()], g["matching_scores0"][()]
    except (AttributeError, OSError, KeyError, TypeError):
        return False
    if m0.shape != (n0,) or s0.shape != (n0,) or not np.issubdtype(m0.dtype, np.integer):
        return False
    return bool(n0 == 0 or (m0.min() >= -1 and m0.max() < n1))


def read_match_group(f, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(matches0 int64, matching_scores0 float32) stored under `key` in an open matches.h5."""
    g = _get(f, key)
    if g is None or any(k not in g for k in REQUIRED_MATCHES):
        raise KeyError(f"'{key}' not in {f.filename}")
    return np.asarray(g["matches0"][()], np.int64), np.asarray(g["matching_scores0"][()], np.float32)


def read_matches(f, name0: str, name1: str, n0: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(matches0, matching_scores0) of a pair from an open matches.h5, as hloc's get_matches: a pair stored the
    other way round is inverted (pass n0, the keypoint count of image 0, to get the full length back)."""
    key = pair_name(name0, name1)
    if _get(f, key) is not None:
        return read_match_group(f, key)
    m1, s1 = read_match_group(f, pair_name(name1, name0))
    if n0 is None:
        n0 = int(m1.max()) + 1 if len(m1) else 0
    return invert_matches(m1, s1, n0)


def invert_matches(matches0: np.ndarray, scores0: np.ndarray, n1: int) -> tuple[np.ndarray, np.ndarray]:
    """Matches of the reversed pair: (matches1 [n1], scores1 [n1]) from matches0 [n0] / scores0 [n0]
    (exact for mutual matches, which are what SAM returns)."""
    m1 = np.full(n1, -1, np.int64)
    s1 = np.zeros(n1, np.float32)
    idx = np.nonzero(matches0 >= 0)[0]
    m1[matches0[idx]] = idx
    s1[matches0[idx]] = scores0[idx]
    return m1, s1


# ---------------------------------------------------------------- safe writing (sam.io.atomic)
def write_group(f, name: str, datasets: dict) -> None:
    """(Re)write the group `name` of an open file with the given arrays."""
    if name in f:
        del f[name]
    g = f.create_group(name)
    for k, v in datasets.items():
        g.create_dataset(k, data=v)


@dataclass
class H5Committer:
    """Buffer groups for an h5 file and commit them copy-on-write (see the module docstring).

    `add(name, datasets)` buffers; `maybe_commit()` commits when `interval` seconds have passed since the
    last commit (and at least 10x the last commit's duration, so copying a big file stays a small overhead)
    or when the buffer holds more than `max_buffer_bytes`; `commit()` always commits. `delete` names groups
    to remove (invalid leftovers). `attrs` are set on the root when the file is created.
    """

    path: Path
    attrs: dict | None = None
    interval: float = 30.0
    max_buffer_bytes: int = 256 << 20

    def __post_init__(self):
        self.path = Path(self.path)
        self._buffer: dict[str, dict] = {}
        self._delete: set[str] = set()
        self._bytes = 0
        self._last = time.monotonic()
        self._last_duration = 0.0
        self.commits = 0

    def __len__(self):
        return len(self._buffer)

    def add(self, name: str, datasets: dict) -> None:
        self._buffer[name] = datasets
        self._bytes += sum(np.asarray(v).nbytes for v in datasets.values())

    def delete(self, name: str) -> None:
        self._delete.add(name)

    def maybe_commit(self) -> bool:
        wait = max(self.interval, 10 * self._last_duration)
        if self._buffer and (time.monotonic() - self._last >= wait or self._bytes >= self.max_buffer_bytes):
            self.commit()
            return True
        return False

    def commit(self) -> None:
        if not self._buffer and not self._delete:
            return
        t = time.perf_counter()
        # Copy-on-write through the one crash-safe writer: a kill leaves the previous file (and a temporary that
        # the next commit removes); every commit holds only finished groups, so it is made even when stopping.
        with atomic_output(self.path, durable=True, commit_when_cancelled=True) as tmp:
            if self.path.exists():
                shutil.copyfile(self.path, tmp)
                mode = "a"
            else:
                mode = "w"
            with open_h5(tmp, mode) as f:
                if mode == "w":
                    for k, v in (self.attrs or {}).items():
                        f.attrs[k] = v
                for name in self._delete:
                    if name in f and name not in self._buffer:
                        del f[name]
                for name, datasets in self._buffer.items():
                    write_group(f, name, datasets)
        self._buffer.clear()
        self._delete.clear()
        self._bytes = 0
        self.commits += 1
        self._last = time.monotonic()
        self._last_duration = time.perf_counter() - t
