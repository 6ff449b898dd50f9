#!/usr/bin/env bash
# SAM-RootSIFT: the LightGlue start against release r2 run on, for the same wall time, one thread each side by
# side (README "SAM-RootSIFT r3: a LightGlue start"). Same data for both: the 850 training pairs of the photo split,
# 6,000 fresh pairs of the 180 training photos and the RootSIFT depth pairs of the 40 rendered training scenes;
# in-loop validation on the split's 150 held-out pairs from step 0.
#   lgstart  LightGlue-ALIKED's transformer on RootSIFT (tools/lightglue_start.py --features rootsift --dustbin 12).
#            Stage A fits what RootSIFT changes, the input projection (and SAM's own parts), with the transformer
#            frozen (lr 1e-3, 150 steps); stage B fine-tunes everything from stage A's last step (lr 5e-5).
#   r2       release r2 (weights/previous/sam_sift_r2.safetensors, shipped when this ran) on, its own recipe
#            (configs/cpu_sift_aug.yaml) at lr 1e-4.
#   bash tools/arms_sift.sh                              # both arms
#   ARMS=lgstart THREADS=2 bash tools/arms_sift.sh --resume   # one arm on both cores, from its last checkpoint
set -e
mkdir -p runs/sift_arms
ARMS=${ARMS:-"lgstart r2"}
THREADS=${THREADS:-1}
LG_STEPS=${LG_STEPS:-1000}
R2_STEPS=${R2_STEPS:-3000}
DATA="--data data/split/train_rootsift.h5 --data data/rootsift/train.h5 --data data/parallax/train_rootsift.h5"
COMMON="--val data/split/val_rootsift.h5 --quiet --set train.num_threads=$THREADS --set data.val_pairs=150 \
  --set train.teacher_weight=0 --set train.val_every=50 --set train.keep_every=50 --set train.checkpoint_every=25"
R=runs/sift_arms
[ -f $R/lgstart_init.safetensors ] || python tools/lightglue_start.py --features rootsift --dustbin 12 \
    --out $R/lgstart_init.safetensors >/dev/null
run_arm() {
  case $1 in
    lgstart)
      # shellcheck disable=SC2086
      [ -f $R/lgstart_a/checkpoint_step0000150.safetensors ] || OMP_NUM_THREADS=$THREADS samcli train \
          --config configs/lightglue_start.yaml $COMMON $DATA --out $R/lgstart_a \
          --set train.init_weights=$R/lgstart_init.safetensors --set train.lr=1e-3 --set train.warmup_steps=10 \
          --set train.schedule_steps=150 --set 'train.freeze=[layers,final_proj,rotary,posenc]' \
          > $R/lgstart_a.log 2>&1
      # shellcheck disable=SC2086
      OMP_NUM_THREADS=$THREADS samcli train --config configs/lightglue_start.yaml $COMMON $DATA --out $R/lgstart \
          --set train.init_weights=$R/lgstart_a/checkpoint_step0000150.safetensors --set train.lr=5e-5 \
          --set train.warmup_steps=30 --set train.schedule_steps="$LG_STEPS" "${@:2}" > $R/lgstart.log 2>&1 ;;
    r2)
      # shellcheck disable=SC2086
      OMP_NUM_THREADS=$THREADS samcli train --config configs/cpu_sift_aug.yaml $COMMON $DATA --out $R/r2 \
          --set train.init_weights=weights/previous/sam_sift_r2.safetensors --set train.lr=1e-4 --set train.warmup_steps=30 \
          --set train.schedule_steps="$R2_STEPS" "${@:2}" > $R/r2.log 2>&1 ;;
    *) echo "unknown arm $1 (lgstart, r2)" >&2; exit 2 ;;
  esac
}
for arm in $ARMS; do run_arm "$arm" "$@" & done
wait
