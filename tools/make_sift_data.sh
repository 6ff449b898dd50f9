#!/usr/bin/env bash
# SAM-RootSIFT's training and validation data on a fresh machine (data/ is not in git), with SIFT's keypoint sizes
# and orientations (model.scale_ori), into data/so/: ~30 min on 2 cores (29 on an AMD EPYC). Steps whose output
# exists are skipped, so an interrupted run resumes.
#   bash tools/make_sift_data.sh
# The recipes are those of README "SAM-RootSIFT r2 … r4" and tools/make_aliked_data.sh (same photos, split, seeds),
# so the validation and test files are the same pairs as before. What it writes:
#   data/train_photos, data/val_photos   links to exactly the photos of each split (180 / 46 photos)
#   data/so/split_train.h5, split_val.h5 the split's 850 / 150 pairs (the trainer's in-loop validation)
#   data/so/train.h5              3,000 fresh pairs (seed 5) of the 180 training photos
#   data/so/parallax_train.h5     depth pairs of 40 rendered training scenes (seeds 100-139); parallax_val.h5 of 12
#                                 validation scenes (seeds 200-211)
#   data/so/val.h5                300 pairs of the 46 held-out photos
#   data/so/hard_val.h5, hard_val2.h5   200 + 600 hard-preset pairs of the held-out photos (seeds 2, 4): selection
#   data/so/hard.h5               200 hard pairs (seed 1) of the held-out photos: a test set, never tuned on
#   data/so/*_swapped.h5          val, hard and parallax_val with the two images exchanged (tools/swap_pairs.py)
set -euo pipefail
cd "$(dirname "$0")/.."
PHOTOS=(--images /usr/share/wallpapers --images /usr/share/backgrounds --images /usr/share/desktop-base)
PACKAGES="plasma-workspace-wallpapers mate-backgrounds gnome-backgrounds ukui-wallpapers desktop-base lomiri-wallpapers
  lomiri-wallpapers-16.04 lomiri-wallpapers-20.04 sway-backgrounds"
# shellcheck disable=SC2086
dpkg -s $PACKAGES >/dev/null 2>&1 || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $PACKAGES >/dev/null
mkdir -p data/split data/so data/rootsift
log() { echo "[$(date +%H:%M:%S)] $*"; }
source tools/scene_helpers.sh  # scene_depth_pairs
pairs() {  # out, then samcli prepare homography's arguments
  local out=$1; shift
  [ -f "$out" ] || samcli prepare homography "$@" --features rootsift --workers 1 >/dev/null
}

log "photo split (180 / 46 photos)"  # the split of tools/make_aliked_data.sh; its 850 / 150 pairs train / validate in the loop
pairs data/split/train_rootsift.h5 "${PHOTOS[@]}" --out data/split/train_rootsift.h5 --val-out data/split/val_rootsift.h5 \
    --num-pairs 1000 --val-fraction 0.15 --seed 3
python tools/link_training_photos.py data/split/train_rootsift.h5 data/train_photos
python tools/link_training_photos.py data/split/val_rootsift.h5 data/val_photos
ln -sf ../split/train_rootsift.h5 data/so/split_train.h5
ln -sf ../split/val_rootsift.h5 data/so/split_val.h5

export OMP_NUM_THREADS=1  # two jobs side by side, one core each
log "rendered scenes and their depth pairs | homography pairs"
{ scene_depth_pairs data/parallax data/train_photos 100 139 rootsift index_rootsift.npz data/so/parallax_train.h5
  scene_depth_pairs data/parallax_val data/val_photos 200 211 rootsift index_rootsift.npz data/so/parallax_val.h5; } &
{ pairs data/so/train.h5 --images data/train_photos --out data/so/train.h5 --num-pairs 3000 --seed 5
  # --only-val writes only --val-out (--out names the train file it would have made)
  pairs data/so/val.h5 "${PHOTOS[@]}" --out data/rootsift/unused_train.h5 --val-out data/so/val.h5 --only-val \
      --num-pairs 300 --val-fraction 0.15 --seed 0
  pairs data/so/hard_val.h5 --images data/val_photos --preset hard --out data/so/hard_val.h5 --num-pairs 200 --seed 2
  pairs data/so/hard_val2.h5 --images data/val_photos --preset hard --out data/so/hard_val2.h5 --num-pairs 600 --seed 4
  pairs data/so/hard.h5 "${PHOTOS[@]}" --out data/rootsift/unused_train.h5 --val-out data/so/hard.h5 --only-val \
      --preset hard --num-pairs 200 --val-fraction 0.15 --seed 1; } &
wait
for f in val hard parallax_val; do
  [ -f "data/so/${f}_swapped.h5" ] || python tools/swap_pairs.py "data/so/$f.h5" "data/so/${f}_swapped.h5"
done
log "done"
