# Continue the shipped model (README "A LightGlue start") two ways for the same wall time, one thread each side by
# side (README "Longer from r8: more depth pairs"): mix = r7's own mix (homography pairs listed three times, ~half the
# draws depth pairs), depth = homography pairs listed once (~74 % of the draws depth pairs of rendered scenes), for
# the rendered-scene pose gap. Both: the shipped weights, lr 2e-5, 20 warm-up steps, a 300-step cosine. The shipped
# weights carry LightGlue's pruning heads (r8), so the model has them too (model.adaptive_heads: not trained, unused
# in training; tools/release_weights.py --width-confidence puts LightGlue's back at release).
#   bash tools/arms_depthmix.sh                          # both arms, one thread each
#   ARMS=depth THREADS=2 bash tools/arms_depthmix.sh     # one arm on both cores (the adopted one, run on)
set -e
mkdir -p runs/depthmix
ARMS=${ARMS:-"mix depth"}
THREADS=${THREADS:-1}
A=data/aliked
COMMON="--config configs/lightglue_start.yaml --val $A/val.h5 --quiet --set train.num_threads=$THREADS \
  --set train.init_weights=weights/sam_aliked.safetensors --set model.adaptive_heads=true \
  --set train.schedule_steps=300 --set train.warmup_steps=20 --set train.val_every=50 --set train.keep_every=50"
for arm in $ARMS; do
  case $arm in
    mix) DATA="--data $A/train_draw3_teacher.h5 --data $A/train_draw3_teacher.h5 --data $A/train_draw3_teacher.h5" ;;
    depth) DATA="--data $A/train_draw3_teacher.h5" ;;
    *) echo "unknown arm $arm (mix, depth)" >&2; exit 2 ;;
  esac
  # shellcheck disable=SC2086
  OMP_NUM_THREADS=$THREADS samcli train $COMMON --out "runs/depthmix/$arm" $DATA --data data/parallax/train_teacher.h5 \
      "$@" > "runs/depthmix/$arm.log" 2>&1 &
done
wait
