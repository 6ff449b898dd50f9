# Continue the shipped r7 (README "A LightGlue start") two ways for the same wall time, one thread each side by side
# (README "Longer from r7: the data mix"): mix = r7's own mix (homography pairs listed three times, ~half the draws
# depth pairs), depth = homography pairs listed once (~74 % of the draws depth pairs of rendered scenes), for the
# rendered-scene pose gap. Both: r7's weights, lr 2e-5, 20 warm-up steps, a 300-step cosine.
set -e
mkdir -p runs/depthmix
A=data/aliked
COMMON="--config configs/lightglue_start.yaml --val $A/val.h5 --quiet --set train.num_threads=1 \
  --set train.init_weights=weights/sam_aliked.safetensors --set train.schedule_steps=300 --set train.warmup_steps=20 \
  --set train.val_every=50 --set train.keep_every=50"
OMP_NUM_THREADS=1 samcli train $COMMON --out runs/depthmix/mix \
  --data $A/train_draw3_teacher.h5 --data $A/train_draw3_teacher.h5 --data $A/train_draw3_teacher.h5 \
  --data data/parallax/train_teacher.h5 > runs/depthmix/mix.log 2>&1 &
OMP_NUM_THREADS=1 samcli train $COMMON --out runs/depthmix/depth \
  --data $A/train_draw3_teacher.h5 --data data/parallax/train_teacher.h5 > runs/depthmix/depth.log 2>&1 &
wait
