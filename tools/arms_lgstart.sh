# Fine-tune the LightGlue start two ways for the same wall time, one thread each side by side (README "A LightGlue
# start"): full = every parameter (lr 2e-5, 250 steps); head = LightGlue's transformer frozen, only SAM's own parts
# after it trained (token grouping, group score, final projection, alpha, beta; lr 1e-4, 700 steps: a step costs
# ~0.35x). Start: python tools/lightglue_start.py --dustbin 36 --out runs/lgstart/init.safetensors (36: the best of
# 33-39 on 96 training pairs of each kind at step 0). Homography pairs listed three times: ~half the draws are depth pairs.
set -e
mkdir -p runs/lgstart
A=data/aliked
COMMON="--config configs/lightglue_start.yaml --val $A/val.h5 --quiet --set train.num_threads=1 \
  --data $A/train_draw3_teacher.h5 --data $A/train_draw3_teacher.h5 --data $A/train_draw3_teacher.h5 \
  --data data/parallax/train_teacher.h5"
OMP_NUM_THREADS=1 samcli train $COMMON --out runs/lgstart/full --set train.schedule_steps=250 \
  --set train.val_every=50 --set train.keep_every=50 > runs/lgstart/full.log 2>&1 &
OMP_NUM_THREADS=1 samcli train $COMMON --out runs/lgstart/head --set train.schedule_steps=700 --set train.lr=1e-4 \
  --set "train.freeze=[layers.,input_proj,posenc,rotary,group_selection]" --set train.val_every=140 \
  --set train.keep_every=140 > runs/lgstart/head.log 2>&1 &
wait
