#!/usr/bin/env bash
# Rebuild the SAM-ALIKED training and validation data on a fresh machine (data/ is not in git), one command:
#   bash tools/make_aliked_data.sh            # ~55-60 min on 2 cores (ALIKED ~1 s per 640x480 image and core)
# Steps whose output exists are skipped, so an interrupted run resumes. What it writes (README "SAM on ALIKED"):
#   data/train_photos, data/val_photos   links to exactly the photos of each split (split seed 0: 180 / 46 photos),
#                                  read off quick RootSIFT pair files of the same split (data/split/)
#   data/aliked/val.h5            300 pairs of the 46 held-out photos (--only-val writes --num-pairs pairs)
#   data/parallax                 40 rendered training scenes (seeds 100-139) and their depth pairs (train.h5)
#   data/parallax_val             12 rendered validation scenes (seeds 200-211), val.h5 (294 pairs)
#   data/aliked/train_draw3.h5    85 % of TRAIN_PAIRS (400) fresh draws (seed 3) of the 180 training photos; the
#                                 rest of the draws (val_draw3.h5) are of the held-out photos
#   data/kpval/val_k1024.h5       100 pairs of the held-out photos at 1024 keypoints (README "Image size")
#   data/aliked/hard.h5           200 hard pairs (--preset hard, seed 1) of the held-out photos: a test set
#   data/rootsift/hard.h5         the same hard pairs' recipe on RootSIFT keypoints (SAM-RootSIFT's test set)
#   data/aliked/train_draw<S>.h5  optional more draws, EXTRA_PAIRS (1300) pairs of the training photos per seed S
#                                 in EXTRA_SEEDS (e.g. EXTRA_SEEDS="4 5"; 22 min per 1300 pairs on 2 cores, + 4 min teacher)
#   *_teacher.h5                  the training files with pretrained LightGlue-ALIKED's labels (samcli prepare teacher)
# Photos: Debian's wallpaper packages (README "Training images" and "SAM on ALIKED" list them; installed if missing).
set -euo pipefail
cd "$(dirname "$0")/.."
TRAIN_PAIRS=${TRAIN_PAIRS:-400}
EXTRA_SEEDS=${EXTRA_SEEDS:-}
EXTRA_PAIRS=${EXTRA_PAIRS:-1300}
PHOTOS=(--images /usr/share/wallpapers --images /usr/share/backgrounds --images /usr/share/desktop-base)
PACKAGES="plasma-workspace-wallpapers mate-backgrounds gnome-backgrounds ukui-wallpapers desktop-base lomiri-wallpapers
  lomiri-wallpapers-16.04 lomiri-wallpapers-20.04 sway-backgrounds"
# shellcheck disable=SC2086
dpkg -s $PACKAGES >/dev/null 2>&1 || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $PACKAGES >/dev/null
mkdir -p data/aliked data/split data/kpval
log() { echo "[$(date +%H:%M:%S)] $*"; }
source tools/scene_helpers.sh  # scene_depth_pairs

split_photos() {  # RootSIFT is ~50x cheaper than ALIKED: the same split's photos, in 5-13 minutes (one core)
  [ -f data/split/train_rootsift.h5 ] || samcli prepare homography "${PHOTOS[@]}" --features rootsift \
      --out data/split/train_rootsift.h5 --val-out data/split/val_rootsift.h5 --num-pairs 1000 --val-fraction 0.15 \
      --seed 3 >/dev/null
  python tools/link_training_photos.py data/split/train_rootsift.h5 data/train_photos
  python tools/link_training_photos.py data/split/val_rootsift.h5 data/val_photos
}


log "photo split"
split_photos
export OMP_NUM_THREADS=1  # two jobs side by side, one core each
log "validation pairs; rendered scenes"
# --only-val writes only --val-out (--out names the train file it would have made)
[ -f data/aliked/val.h5 ] || samcli prepare homography "${PHOTOS[@]}" --features aliked --out data/aliked/unused_train.h5 \
    --val-out data/aliked/val.h5 --only-val --num-pairs 300 --val-fraction 0.15 --seed 0 >/dev/null &
{ scene_depth_pairs data/parallax data/train_photos 100 139 aliked index.npz data/parallax/train.h5
  scene_depth_pairs data/parallax_val data/val_photos 200 211 aliked index.npz data/parallax_val/val.h5; } &
wait
log "fresh training pairs"
[ -f data/aliked/train_draw3.h5 ] || samcli prepare homography "${PHOTOS[@]}" --features aliked \
    --out data/aliked/train_draw3.h5 --val-out data/aliked/val_draw3.h5 --num-pairs "$TRAIN_PAIRS" --val-fraction 0.15 \
    --seed 3 --workers 2 >/dev/null
EXTRA=()
for s in $EXTRA_SEEDS; do  # all pairs of the training photos: no validation part
  log "more training pairs, seed $s"
  [ -f "data/aliked/train_draw$s.h5" ] || samcli prepare homography --images data/train_photos --features aliked \
      --out "data/aliked/train_draw$s.h5" --num-pairs "$EXTRA_PAIRS" --seed "$s" --workers 2 >/dev/null
  EXTRA+=("data/aliked/train_draw$s")
done
unset OMP_NUM_THREADS
for f in data/aliked/train_draw3 "${EXTRA[@]}" data/parallax/train; do
  [ -f "${f}_teacher.h5" ] || { log "teacher labels of $f.h5"; samcli prepare teacher --data "$f.h5" --out "${f}_teacher.h5" >/dev/null; }
done
# test sets last: training can start once the teacher labels exist
export OMP_NUM_THREADS=1
log "1024-keypoint validation pairs"  # README "Image size"
[ -f data/kpval/val_k1024.h5 ] || samcli prepare homography --images data/val_photos --features aliked \
    --out data/kpval/val_k1024.h5 --num-pairs 100 --num-keypoints 1024 --seed 7 --workers 2 >/dev/null
log "hard test pairs"  # README "Results"; never trained or tuned on
[ -f data/aliked/hard.h5 ] || samcli prepare homography "${PHOTOS[@]}" --features aliked --out data/aliked/unused_train.h5 \
    --val-out data/aliked/hard.h5 --only-val --preset hard --num-pairs 200 --val-fraction 0.15 --seed 1 --workers 2 >/dev/null
mkdir -p data/rootsift
[ -f data/rootsift/hard.h5 ] || samcli prepare homography "${PHOTOS[@]}" --features rootsift --out data/rootsift/unused_train.h5 \
    --val-out data/rootsift/hard.h5 --only-val --preset hard --num-pairs 200 --val-fraction 0.15 --seed 1 --workers 2 >/dev/null
log "done"
