"""A folder of links to exactly the photos a pair file was made from (e.g. the train split), so that other data
(`samcli prepare synthetic-scene --textures FOLDER`) never uses a held-out photo.

    python tools/link_training_photos.py data/aliked/train.h5 data/train_photos
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from sam.data.pairs import open_pairs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", type=Path)
    ap.add_argument("out", type=Path)
    a = ap.parse_args()
    with open_pairs(a.pairs) as f:
        sources = sorted({str(f["pairs"][k].attrs["source"]) for k in f["pairs"]})
    a.out.mkdir(parents=True, exist_ok=True)
    for i, src in enumerate(sources):
        link = a.out / f"{i:03d}{Path(src).suffix}"
        if not link.exists():
            os.symlink(src, link)
    print(f"{a.out}: {len(sources)} photos of {a.pairs}")


if __name__ == "__main__":
    main()
