#!/usr/bin/env bash
# SAM-RootSIFT's training and validation data again, with SIFT's keypoint sizes and orientations (model.scale_ori),
# into data/so/ (README "SAM-RootSIFT: keypoint sizes and orientations"): the homography pair files are completed by drawing every pair again
# (tools/add_scale_ori.py checks that it gives the stored keypoints), the depth pairs are extracted again from the
# renders with the same index. Of data/rootsift/train.h5 the first 3,000 of its 6,000 pairs (time). ~35 min on both
# cores, the training part first:
#   bash tools/make_sift_scale_ori_data.sh          (PART=train or PART=eval for one part; W=1 for one worker)
set -euo pipefail
W=${W:-2}
PART=${PART:-"train eval"}
mkdir -p data/so
add() { [ -f "$2" ] || python tools/add_scale_ori.py "$1" "$2" --workers "$W" "${@:3}"; }
depth() { [ -f "$2" ] || samcli prepare depth-pairs --index "$1" --features rootsift --num-keypoints 512 --long-side 640 \
    --out "$2"; }
swap() { [ -f "$2" ] || python tools/swap_pairs.py "$1" "$2"; }
for part in $PART; do
  case $part in
    train)
      add data/split/val_rootsift.h5 data/so/split_val.h5         # the trainer's in-loop validation
      add data/split/train_rootsift.h5 data/so/split_train.h5
      add data/rootsift/train.h5 data/so/train.h5 --max-pairs 3000
      depth data/parallax/index_rootsift.npz data/so/parallax_train.h5 ;;
    eval)
      add data/rootsift_hard/hard_val.h5 data/so/hard_val.h5
      add data/rootsift/val.h5 data/so/val.h5
      add data/rootsift/hard.h5 data/so/hard.h5
      depth data/parallax_val/index_rootsift.npz data/so/parallax_val.h5
      swap data/so/val.h5 data/so/val_swapped.h5
      swap data/so/hard.h5 data/so/hard_swapped.h5
      swap data/so/parallax_val.h5 data/so/parallax_val_swapped.h5 ;;
    *) echo "unknown part $part (train, eval)" >&2; exit 2 ;;
  esac
done
