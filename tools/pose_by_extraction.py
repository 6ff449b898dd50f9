"""Relative pose of rendered scenes (exact depth and pose) by ALIKED extraction and matcher: which part of the
pipeline moves pose AUC (issue #44, deliverable 4).

Extractions, each at 2048 keypoints by default:
- kornia-own: kornia's detector (strict maxima) at the image's own size, the project's ALIKED before 2026-12-23;
- reference-own: the reference `simple_nms` detector at the image's own size;
- as-matched: the reference detector with the reference resize (long side 1024, smaller images upsampled), what
  `samcli match` / `match-pairs` extract.
Matchers: `sam` (with --weights, repeatable as NAME=WEIGHTS) and `lightglue` (pretrained, adaptive), and the pose
estimator's settings as `samcli eval pose` has them (OpenCV RANSAC, 1 px over the mean focal, confidence 0.99999).

    python tools/pose_by_extraction.py --index data/parallax_val_m/index.npz --out runs/pose_extraction.json \
        --sam r9=sam_aliked --max-pairs 120
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

EXTRACTIONS = ("kornia-own", "reference-own", "as-matched")


def extractor_for(extraction: str, max_keypoints: int):
    from sam.features import AsMatched
    from sam.features.aliked import ALIKEDExtractor

    if extraction == "kornia-own":
        return ALIKEDExtractor(max_keypoints, detection="kornia", upsample=False)
    if extraction == "reference-own":
        return ALIKEDExtractor(max_keypoints, detection="reference", upsample=False)
    return AsMatched(ALIKEDExtractor(max_keypoints, detection="reference", upsample=True))


def main(argv=None) -> int:
    from sam.eval.baselines import build_matcher
    from sam.eval.pose import evaluate_pose, megadepth_samples, summarize_pose
    from sam.io.weights import weights_path

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--index", required=True, type=Path, help="samcli prepare megadepth index of rendered scenes")
    ap.add_argument("--out", required=True, type=Path, help="JSON of every run's summary")
    ap.add_argument("--sam", action="append", default=[], help="NAME=WEIGHTS (a path or a shipped name); repeatable")
    ap.add_argument("--no-lightglue", action="store_true")
    ap.add_argument("--extractions", default=",".join(EXTRACTIONS))
    ap.add_argument("--max-keypoints", type=int, default=2048)
    ap.add_argument("--max-pairs", type=int, default=None)
    args = ap.parse_args(argv)

    matchers = [(name, "sam", weights_path(w)) for name, w in (s.split("=", 1) for s in args.sam)]
    if not args.no_lightglue:
        matchers.append(("lightglue", "lightglue", None))
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for extraction in args.extractions.split(","):
        extractor = extractor_for(extraction, args.max_keypoints)
        for name, kind, weights in matchers:
            key = f"{name} / {extraction}"
            if key in results:
                continue
            m = build_matcher(kind, weights, "cpu")
            samples = megadepth_samples(args.index, None, None, args.max_pairs, [])
            per_pair, _, _ = evaluate_pose(samples, m, extractor)
            s = summarize_pose(per_pair)
            results[key] = {"pairs": s["pairs"], "auc": s["auc"], "precision": s["precision"],
                            "matching_score": s["matching_score"],
                            "matches_per_pair": s["matches_per_pair"],
                            "keypoints": sum(p["keypoints0"] for p in per_pair) / max(len(per_pair), 1)}
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=1))
            auc = " / ".join(f"{v:.1f}" for v in s["auc"].values())
            print(f"| {name} | {extraction} | {results[key]['keypoints']:.0f} | {auc} | {s['precision']:.1f} | "
                  f"{s['matches_per_pair']:.0f} | {s['pairs']} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
