"""Complete SIFT homography pair files written before they stored keypoint sizes and orientations (model.scale_ori):
    python tools/add_scale_ori.py SRC.h5 DST.h5 [--workers 2] [--max-pairs N]
Every pair is drawn again from its photo and seed and must give the stored keypoints and descriptors exactly
(sam.data.prepare.add_scale_ori). Depth pairs are extracted again instead: `samcli prepare depth-pairs --index INDEX`
without a features cache (tools/make_sift_scale_ori_data.sh; README "SAM-RootSIFT: keypoint sizes and orientations")."""
import argparse
import sys
import time

from sam.data.prepare import add_scale_ori


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--max-pairs", type=int, default=None, help="only the first N pairs")
    a = ap.parse_args()
    start = time.time()
    try:
        report = add_scale_ori(a.src, a.dst, a.workers, a.max_pairs)
    except (ValueError, FileExistsError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"{a.dst}: {report['pairs']} pairs completed in {time.time() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
