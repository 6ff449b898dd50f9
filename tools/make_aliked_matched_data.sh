#!/usr/bin/env bash
# Training data for SAM-ALIKED on the features `samcli match` gives it (`--as-matched`: the reference pipeline, long
# side 1024, 640x480 views upsampled), from the photo split of tools/make_aliked_data.sh (data/train_photos,
# data/val_photos; run that script's split first). Writes $OUT/:
#   train.h5 (+ _teacher): TRAIN_PAIRS homography pairs of the training photos (train preset, seed 11);
#   val.h5: VAL_PAIRS pairs of the held-out photos (seed 12), for the in-loop check;
#   parallax_train.h5 (+ _teacher): depth pairs of SCENES rendered training scenes (seeds 100...), in data/parallax_m.
# Every step whose output exists is skipped. ~35 min on 2 cores (AMD EPYC, 2026-12-23).
# The equal-time control (docs/experiments.md): EXTRACTION= OUT=data/control SCENES_DIR=data/parallax_c makes the same
# pairs with features at the views' own size; it renders no scene twice (the scenes of data/parallax_m are linked).
# PHOTOMETRIC=hard (or moderate) renders the scenes anew, every view degraded as a camera would (`synthetic-scene
# --photometric`): the same cameras and geometry as the clean scenes, capture-like pixels. LAYOUT=room renders rooms
# instead (`synthetic-scene --layout room`: painted walls, photos on the boxes and posters only; the same cameras).
set -euo pipefail
cd "$(dirname "$0")/.."
TRAIN_PAIRS=${TRAIN_PAIRS:-300}
VAL_PAIRS=${VAL_PAIRS:-50}
SCENES=${SCENES:-20}
EXTRACTION=${EXTRACTION---as-matched}   # empty: features at the views' own size
OUT=${OUT:-data/matched}
SCENES_DIR=${SCENES_DIR:-data/parallax_m}
PHOTOMETRIC=${PHOTOMETRIC:-}
LAYOUT=${LAYOUT:-}
[ -d data/train_photos ] && [ -d data/val_photos ] || { echo "error: no photo split: run tools/make_aliked_data.sh first" >&2; exit 1; }
# existing scenes are skipped, so degraded ones need a folder of their own, not the clean scenes' folder
[ -z "$PHOTOMETRIC$LAYOUT" ] || [ "$SCENES_DIR" != data/parallax_m ] || { echo "error: PHOTOMETRIC and LAYOUT need their own SCENES_DIR (data/parallax_m holds the clean textured scenes)" >&2; exit 1; }
mkdir -p "$OUT" "$SCENES_DIR"
for s in data/parallax_m/scene*; do  # the rendered scenes are the same whatever the extraction
  [ -n "$PHOTOMETRIC$LAYOUT" ] || [ "$SCENES_DIR" = data/parallax_m ] || [ -e "$SCENES_DIR/${s##*/}" ] || ln -s "$(realpath "$s")" "$SCENES_DIR/"
done
log() { echo "[$(date +%H:%M:%S)] $*"; }
source tools/scene_helpers.sh  # scene_depth_pairs
export OMP_NUM_THREADS=1  # two jobs side by side, one core each
log "homography pairs; rendered scenes"
{ [ -f $OUT/train.h5 ] || samcli prepare homography --images data/train_photos --features aliked $EXTRACTION \
      --out $OUT/train.h5 --num-pairs "$TRAIN_PAIRS" --seed 11 >/dev/null
  [ -f $OUT/val.h5 ] || samcli prepare homography --images data/val_photos --features aliked $EXTRACTION \
      --out $OUT/val.h5 --num-pairs "$VAL_PAIRS" --seed 12 >/dev/null; } &
SCENE_FLAGS="${PHOTOMETRIC:+--photometric $PHOTOMETRIC} ${LAYOUT:+--layout $LAYOUT}" CACHE_FLAGS=$EXTRACTION scene_depth_pairs "$SCENES_DIR" data/train_photos 100 $((100 + SCENES - 1)) aliked index.npz \
    $OUT/parallax_train.h5 &
wait
unset OMP_NUM_THREADS
for f in "$OUT/train" "$OUT/parallax_train"; do
  [ -f "${f}_teacher.h5" ] || { log "teacher labels of $f.h5"; samcli prepare teacher --data "$f.h5" --out "${f}_teacher.h5" >/dev/null; }
done
log "done"
