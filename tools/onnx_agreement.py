"""How often SAM on onnxruntime (--runtime onnx) gives PyTorch fp32's matches: matches0 of every keypoint compared, on
the same features, per model and keypoint cap. Pairs: graf1/graf3 (assets), the opencv-doc pairs when installed
(box / box_in_scene, aero1 / aero3) and a rendered scene's GT pairs (samcli prepare synthetic-scene --out SCENE
--views 6 --seed 21 --textures procedural; tools/onnx_agreement.sh makes it).

python tools/onnx_agreement.py [--scene DIR] [--weights sam_aliked,sam_sift] [--keypoints 512,1024,2048]
    [--out report.json]   ->  a Markdown table on stdout.
"""
from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

ASSETS = Path(__file__).resolve().parents[1] / "assets"
OPENCV = Path("/usr/share/doc/opencv-doc/examples/data")


def pairs(scene: Path | None) -> list[tuple[str, Path, Path]]:
    out = [("graf", ASSETS / "graf1.png", ASSETS / "graf3.png")]
    for a, b in (("box.png", "box_in_scene.png"), ("aero1.jpg", "aero3.jpg")):
        if (OPENCV / a).is_file() and (OPENCV / b).is_file():
            out.append((a.split(".")[0], OPENCV / a, OPENCV / b))
    if scene is not None:
        root = next(Path(scene).rglob("pairs_gt.txt")).parent
        images = next(root.rglob("imgs"))
        for line in (root / "pairs_gt.txt").read_text().splitlines():
            n0, n1 = line.split()[:2]
            out.append((f"scene {n0[5:8]}-{n1[5:8]}", images / n0, images / n1))
    return out


def main():
    import numpy as np
    import torch

    from sam.io.images import decode_image
    from sam.matching import Matcher
    from sam.onnx.runtime import OnnxSAM, cached_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=None)
    ap.add_argument("--weights", default="sam_aliked,sam_sift")
    ap.add_argument("--keypoints", default="512,1024,2048")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    todo = pairs(args.scene)
    rows = []
    for weights in args.weights.split(","):
        torch_matcher = Matcher(weights, 2048, dtype="float32")
        onnx_sam = OnnxSAM(cached_model(torch_matcher.weights), threads=args.threads)
        for cap in (int(k) for k in args.keypoints.split(",")):
            torch_matcher.extractor.max_keypoints = cap
            if hasattr(torch_matcher.extractor, "net") and hasattr(torch_matcher.extractor.net, "max_num_keypoints"):
                torch_matcher.extractor.net.max_num_keypoints = cap
            onnx_matcher = copy.copy(torch_matcher)
            onnx_matcher.model, onnx_matcher.runtime = onnx_sam, "onnx"
            same = total = matches = identical_pairs = 0
            worst = (1.0, "")
            for name, p0, p1 in todo:
                f0, f1 = (torch_matcher.extract(image, None, None, size) for image, size in map(decode_image, (p0, p1)))
                a = torch_matcher.match_features(f0, f1)["matches0"]
                b = onnx_matcher.match_features(f0, f1)["matches0"]
                eq = int((a == b).sum())
                same, total, matches = same + eq, total + len(a), matches + int((a >= 0).sum())
                identical_pairs += int(eq == len(a))
                if len(a) and eq / len(a) < worst[0]:
                    worst = (eq / len(a), name)
            rows.append({"weights": weights, "keypoints": cap, "pairs": len(todo), "identical_pairs": identical_pairs,
                         "keypoints_compared": total, "same_matches0": same, "torch_matches": matches,
                         "agreement": same / max(total, 1), "worst_pair": worst[1], "worst_agreement": worst[0]})
            print(json.dumps(rows[-1]), flush=True)
    lines = [f"onnxruntime fp32 vs PyTorch fp32, matches0 per keypoint; {time.strftime('%Y-%m-%d')}; pairs: "
             + ", ".join(n for n, _, _ in todo), "",
             "| weights | keypoints (cap) | pairs identical | keypoints compared | same matches0 | agreement | worst pair |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['weights']} | {r['keypoints']} | {r['identical_pairs']} / {r['pairs']} | "
                     f"{r['keypoints_compared']} | {r['same_matches0']} | {100 * r['agreement']:.2f} % | "
                     f"{r['worst_pair'] or '-'} ({100 * r['worst_agreement']:.2f} %) |")
    print("\n".join(lines))
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
