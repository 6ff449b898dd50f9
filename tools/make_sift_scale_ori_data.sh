#!/usr/bin/env bash
# SAM-RootSIFT's training and validation data again, with SIFT's keypoint sizes and orientations (model.scale_ori),
# into data/so/ (README "SAM-RootSIFT r7"): the homography pair files are completed by drawing every pair again
# (tools/add_scale_ori.py checks that it gives the stored keypoints), the depth pairs are extracted again from the
# renders with the same index. Of data/rootsift/train.h5 the first 3,000 of its 6,000 pairs (time). ~30 min on both cores.
#   bash tools/make_sift_scale_ori_data.sh          (W=1 for one worker)
set -euo pipefail
W=${W:-2}
mkdir -p data/so
add() { [ -f "$2" ] || python tools/add_scale_ori.py "$1" "$2" --workers "$W" "${@:3}"; }
add data/rootsift_hard/hard_val.h5 data/so/hard_val.h5
add data/rootsift/val.h5 data/so/val.h5
add data/split/val_rootsift.h5 data/so/split_val.h5
add data/rootsift/hard.h5 data/so/hard.h5
add data/split/train_rootsift.h5 data/so/split_train.h5
add data/rootsift/train.h5 data/so/train.h5 --max-pairs 3000
for d in parallax_val:val parallax:train; do
  src=${d%%:*}; name=${d##*:}
  [ -f data/so/${src}_$name.h5 ] || samcli prepare depth-pairs --index data/$src/index_rootsift.npz --features rootsift \
      --num-keypoints 512 --long-side 640 --out data/so/${src}_$name.h5
done
for s in val hard; do
  [ -f data/so/${s}_swapped.h5 ] || python tools/swap_pairs.py data/so/$s.h5 data/so/${s}_swapped.h5
done
[ -f data/so/parallax_val_val_swapped.h5 ] || python tools/swap_pairs.py data/so/parallax_val_val.h5 data/so/parallax_val_val_swapped.h5
