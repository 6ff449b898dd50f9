"""How many matches two SAM weights files of one architecture agree on, on the same keypoints: how the float16
storage of the shipped weights was checked against their float32 releases (docs/training.md "Shipped files").

    git show 35e5404:weights/sam_aliked.safetensors > /tmp/sam_aliked_fp32.safetensors
    python tools/weights_agreement.py /tmp/sam_aliked_fp32.safetensors sam_aliked PAIRS.txt [--max-keypoints 2048]

PAIRS.txt: one `image0 image1` per line (paths). Both models run in float32 on the features of the first one's
extractor; prints, per pair and in all, the matches of each and the share of keypoints whose match (or none) agrees.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from sam.io.images import decode_image
from sam.matching import Matcher


def agreement(a: Matcher, b: Matcher, pairs) -> dict:
    """Per pair (name0, name1, matches of a, of b, keypoints of image 0 whose matches0 entry is the same)."""
    rows = []
    for p0, p1 in pairs:
        f0, f1 = (a.extract(image, original_size=size) for image, size in (decode_image(p0), decode_image(p1)))
        m_a, m_b = a.match_features(f0, f1)["matches0"], b.match_features(f0, f1)["matches0"]
        rows.append((p0, p1, int((m_a >= 0).sum()), int((m_b >= 0).sum()), int((m_a == m_b).sum()), len(m_a)))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights_a")
    ap.add_argument("weights_b")
    ap.add_argument("pairs")
    ap.add_argument("--max-keypoints", type=int, default=2048)
    args = ap.parse_args(argv)
    try:
        pairs = [line.split()[:2] for line in open(args.pairs) if line.strip() and not line.startswith("#")]
        a, b = (Matcher(w, args.max_keypoints, dtype="float32") for w in (args.weights_a, args.weights_b))
        if a.features != b.features:
            raise ValueError(f"the weights run on different features: {a.features} and {b.features}")
        rows = agreement(a, b, pairs)
    except (OSError, ValueError) as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    for p0, p1, n_a, n_b, same, n in rows:
        print(f"{p0} {p1}: matches {n_a} / {n_b}, same entry {same}/{n}")
    tot = np.array([r[2:] for r in rows]).sum(0)
    print(f"all {len(rows)} pairs: matches {tot[0]} / {tot[1]}, keypoints with a different match: {tot[3] - tot[2]} "
          f"of {tot[3]} ({100 * (tot[3] - tot[2]) / max(1, tot[3]):.3f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
