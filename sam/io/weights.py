"""Released weights: safetensors with the model config as JSON metadata. Nothing else is loaded:
no pickles, so a weights file can never run code. File formats only: building a SAM from a file is
sam.model.pretrained.load_sam."""
from __future__ import annotations

import hashlib
import json
from importlib import resources
from pathlib import Path

import torch

from .atomic import atomic_output

FORMAT = "sam-matcher"
# The shipped weights are package data (sam/weights/, each with its model card): an installed wheel finds them
# wherever it lives, and a checkout finds the same files, so nothing depends on the working folder.
SHIPPED_DIR = Path(str(resources.files("sam") / "weights"))
SHIPPED = {  # name -> what it is (samcli --weights NAME)
    "sam_aliked": "SAM on ALIKED-n16 keypoints, release r9 (the default)",
    "sam_sift": "SAM on OpenCV RootSIFT, release r7 (no learned extractor)",
}
ALIKED_WEIGHTS = SHIPPED_DIR / "sam_aliked.safetensors"
SIFT_WEIGHTS = SHIPPED_DIR / "sam_sift.safetensors"
DEFAULT_WEIGHTS = ALIKED_WEIGHTS


def weights_path(weights=None) -> Path:
    """The file behind a --weights value: None -> the default; an existing file -> itself; a shipped model's name
    (`sam_sift`) -> its file in the package. FileNotFoundError, in one line, naming the shipped models otherwise."""
    if weights is None or str(weights) == "":
        return DEFAULT_WEIGHTS
    path = Path(weights)
    if path.is_file():
        return path
    name = path.name[: -len(".safetensors")] if path.name.endswith(".safetensors") else path.name
    if path.parent == Path(".") and name in SHIPPED:
        return SHIPPED_DIR / f"{name}.safetensors"
    raise FileNotFoundError(f"weights not found: {weights} (a .safetensors file, or a shipped model: "
                            f"{', '.join(SHIPPED)})")


STORAGE_DTYPES = {"float32": torch.float32, "float16": torch.float16}


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes: which weights made a stored result."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_weights(model, path, extra: dict | None = None, storage: str = "float32") -> None:
    """`model`'s state and config as a SAM safetensors file. storage "float16" halves the file (the shipped
    weights: their matches equal float32's on graf and all but a few in 10^4 on validation, docs/training.md);
    loading always gives float32 parameters."""
    from safetensors.torch import save_file

    if storage not in STORAGE_DTYPES:
        raise ValueError(f"unknown storage '{storage}': one of {', '.join(STORAGE_DTYPES)}")
    dtype = STORAGE_DTYPES[storage]
    state = {k: (v.to(dtype) if v.is_floating_point() else v).detach().cpu().contiguous()
             for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "config": json.dumps(model.conf)}
    meta.update({k: json.dumps(v) for k, v in (extra or {}).items()})
    with atomic_output(path) as tmp:
        save_file(state, str(tmp), metadata=meta)


def convert_storage(src, dst, storage: str = "float16") -> None:
    """Rewrite a SAM safetensors file with its floating tensors stored as `storage`, metadata kept (how the
    shipped files were made from their float32 releases, docs/training.md)."""
    from safetensors.torch import save_file

    state, meta = read_weights(src)
    dtype = STORAGE_DTYPES[storage]
    state = {k: (v.to(dtype) if v.is_floating_point() else v).contiguous() for k, v in state.items()}
    with atomic_output(dst) as tmp:
        save_file(state, str(tmp), metadata={**meta, "storage": json.dumps(storage)})


def read_safetensors(path) -> tuple[dict, dict]:
    """(tensors, metadata) of a safetensors file; ValueError, in one line, for a pickle or anything else."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"not found: {path}")
    with open(path, "rb") as f:
        head = f.read(9)
    # safetensors: 8-byte little-endian header length, then the JSON header
    n = int.from_bytes(head[:8], "little") if len(head) == 9 else 0
    if not (head[8:9] == b"{" and 0 < n <= path.stat().st_size - 8):
        if head[:2] == b"PK" or (head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05")):
            raise ValueError(f"{path} is a pickle/torch checkpoint: only safetensors files are loaded")
        raise ValueError(f"corrupt or unreadable safetensors file: {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            return {k: f.get_tensor(k) for k in f.keys()}, f.metadata() or {}
    except Exception as e:  # safetensors raises its own error types for corrupt headers
        raise ValueError(f"corrupt or unreadable safetensors file: {path}") from e


def read_weights(path) -> tuple[dict, dict]:
    """(state_dict, metadata) of a SAM safetensors file; ValueError for anything else."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights not found: {path}")
    state, meta = read_safetensors(path)
    if meta.get("format") != FORMAT or "config" not in meta:
        raise ValueError(f"{path} holds no SAM model (missing '{FORMAT}' metadata)")
    return state, meta


def state_mismatch(state: dict, model) -> str | None:
    """None when `state` has exactly `model`'s tensor names and shapes, else what differs, in one line."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    reshaped = [k for k in expected if k in state and state[k].shape != expected[k].shape]
    if not (missing or unexpected or reshaped):
        return None
    example = (missing or unexpected or reshaped)[0]
    return (f"{len(missing)} tensors missing, {len(unexpected)} unexpected, {len(reshaped)} of another shape "
            f"(e.g. '{example}')")


def torch_load_tensors(path):
    """torch.load with weights_only=True (never runs pickled code), without torch's warning about foreign
    pickle protocols that it prints before refusing them. Raises what torch.load raises."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.load(str(path), map_location="cpu", weights_only=True)
