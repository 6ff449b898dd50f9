"""The pose table of docs/pipeline.md: `samcli reconstruct` outputs against a rendered scene's true poses.

    python tools/pose_error.py SCENE LABEL=OUT [LABEL=OUT ...] [--json report.json]

SCENE: a scene of `samcli prepare synthetic-scene` (NAME/, with dense0/sparse, the true model) or any COLMAP model
folder with the true poses; OUT: a folder of `samcli reconstruct` (sparse/0, summary.json, matches.h5). For each run:
registered images, rotation / camera-centre error after a Sim(3) alignment of the centres (Umeyama, over the
registered images: sam.reconstruction.pose_errors), points, reprojection error, track length, and the seconds its
features + matches and all stages took when they were made (summary.json). Runs on Ray (summary.json "ray_workers")
get a speed-up line against the 1-worker run, and runs whose matches.h5 are bit-identical are named.
"""
from __future__ import annotations

import argparse
import json
import sys
from itertools import combinations
from pathlib import Path

import numpy as np


def true_poses(scene: Path) -> dict:
    from sam.data.colmap import find_model, read_model

    folder = scene / "dense0" / "sparse" if find_model(scene) is None else scene
    views, _ = read_model(folder)
    return {v.name: v.pose for v in views}


def same_h5(a: Path, b: Path) -> bool:
    import h5py

    def read(path):
        out = {}
        with h5py.File(path, "r") as f:
            f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
        return out

    x, y = read(a), read(b)
    return x.keys() == y.keys() and all(x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]) for k in x)


def row(label: str, out: Path, poses: dict) -> dict:
    import pycolmap

    from sam.reconstruction import pose_errors

    summary = json.loads((out / "summary.json").read_text())
    model = summary["model"] or {}
    errors = pose_errors(pycolmap.Reconstruction(str(out / "sparse" / "0")), poses) if summary["model"] else {}
    made = summary.get("seconds_made") or summary["seconds"]
    return {"label": label, "out": str(out), "matcher": summary["matcher"], "features": summary["features"],
            "pairs": summary["pairs"], "ray_workers": summary.get("ray_workers"),
            "registered": model.get("registered_images", 0), "images": summary["images"],
            "rotation_deg": errors.get("rotation_deg"), "translation": errors.get("translation"),
            "points3D": model.get("points3D"), "reprojection_px": model.get("mean_reprojection_error_px"),
            "track_length": model.get("mean_track_length"),
            "seconds_matching": made.get("matching"), "seconds_total": round(sum(v or 0 for v in made.values()), 1)}


def fmt(v, spec):
    return "–" if v is None else format(v, spec)


def table(rows: list[dict]) -> str:
    lines = ["| run | matcher | features | registered | rotation error median / max (°) | centre error median / max "
             "(% of extent) | 3D points | reprojection (px) | track length | features + matches (s) | all stages (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rot, tr = r["rotation_deg"] or {}, r["translation"] or {}
        lines.append(f"| {r['label']} | {r['matcher']} | {r['features']} | {r['registered']} / {r['images']} | "
                     f"{fmt(rot.get('median'), '.2f')} / {fmt(rot.get('max'), '.2f')} | "
                     f"{fmt(tr.get('median_pct_extent'), '.2f')} / {fmt(tr.get('max_pct_extent'), '.2f')} | "
                     f"{fmt(r['points3D'], 'd')} | {fmt(r['reprojection_px'], '.2f')} | {fmt(r['track_length'], '.2f')} | "
                     f"{fmt(r['seconds_matching'], '.0f')} | {fmt(r['seconds_total'], '.0f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene", type=Path)
    p.add_argument("runs", nargs="+", help="LABEL=OUT")
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = p.parse_args(argv)
    try:
        poses = true_poses(args.scene)
        runs = []
        for item in args.runs:
            label, sep, out = item.partition("=")
            if not sep or not out:
                raise ValueError(f"'{item}': give LABEL=OUT")
            if not (Path(out) / "summary.json").is_file():
                raise FileNotFoundError(f"{out} holds no summary.json of samcli reconstruct")
            runs.append((label, Path(out)))
        rows = [row(label, out, poses) for label, out in runs]
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(table(rows))
    ray = {r["ray_workers"]: r for r in rows if r["ray_workers"]}
    if 1 in ray:
        for n, r in sorted(ray.items()):
            if n != 1 and r["seconds_matching"]:
                print(f"\nRay, features + matches: {n} workers {r['seconds_matching']:.0f} s, 1 worker "
                      f"{ray[1]['seconds_matching']:.0f} s: {ray[1]['seconds_matching'] / r['seconds_matching']:.2f}x")
    for (la, a), (lb, b) in combinations(runs, 2):
        if all((o / n).is_file() for o in (a, b) for n in ("features.h5", "matches.h5")):
            ra, rb = next(r for r in rows if r["label"] == la), next(r for r in rows if r["label"] == lb)
            if (ra["matcher"], ra["features"], ra["pairs"]) == (rb["matcher"], rb["features"], rb["pairs"]):
                same = same_h5(a / "features.h5", b / "features.h5") and same_h5(a / "matches.h5", b / "matches.h5")
                print(f"\n{la} and {lb}: features.h5 and matches.h5 {'bit-identical' if same else 'differ'}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
