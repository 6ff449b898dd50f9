"""JSON reports of the evaluations, written atomically. Infinite or NaN numbers (a failed homography's
corner error) become null, so every report is strict JSON."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..io.atomic import write_text_atomic


def to_jsonable(obj):
    """numpy scalars/arrays -> Python, inf/nan -> None, Paths -> str, tuples -> lists (recursively)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def save_report(report: dict, path) -> Path:
    path = Path(path)
    write_text_atomic(path, json.dumps(to_jsonable(report), indent=1, allow_nan=False) + "\n")
    return path


def load_report(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"report not found: {path}")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not a JSON report") from e
    if not isinstance(doc, dict):
        raise ValueError(f"{path} is not a JSON report")
    return doc
