"""Write pairs with image 0 and image 1 exchanged (README "Pair augmentation"), to check that a matcher does not
depend on which image comes first: a pair h5 file (`samcli eval homography` / `eval depth-pairs`) or a SuperGlue
pairs text file with ground truth (`samcli eval pose --pairs`).
    python tools/swap_pairs.py data/aliked/val.h5 data/aliked/val_swapped.h5
    python tools/swap_pairs.py data/hires_val/scene200/pairs_gt.txt data/hires_val/scene200/pairs_gt_swapped.txt"""
import sys
from pathlib import Path

from sam.data.augment import swap_pair_file
from sam.eval.pose import format_pose_pairs, read_pose_pairs, swap_pose_pair

if len(sys.argv) != 3:
    sys.exit("usage: python tools/swap_pairs.py IN OUT   (pair .h5 or SuperGlue pairs .txt)")
src, dst = map(Path, sys.argv[1:])
try:
    if src.suffix == ".txt":
        if dst.exists():
            raise ValueError(f"{dst} exists: give a new file name (nothing is overwritten)")
        pairs = [swap_pose_pair(p) for p in read_pose_pairs(src)]
        dst.write_text(format_pose_pairs(pairs))
        n = len(pairs)
    else:
        n = swap_pair_file(src, dst)
except (FileNotFoundError, ValueError) as e:
    sys.exit(f"error: {e}")
print(f"{n} pairs written to {dst} with the images exchanged")
