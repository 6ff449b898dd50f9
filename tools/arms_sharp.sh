# Fine-tune from the shipped weights, equal steps, one thread each side by side (README "Attention that attends", "Fine-tuning the shipped model"):
# ctrl = r5 (the release before r6) as it is; rope_qk8 = the same with rotary added and Q = K = 8 x orthogonal per layer
# (python tools/grow_layers.py weights/previous/sam_aliked_r5.safetensors --rotary --qk-gain 8 --out runs/sharp/init_rope_qk8.safetensors)
set -e
mkdir -p runs/sharp
COMMON="--config configs/cpu_aliked_parallax.yaml --val data/aliked/val.h5 --quiet --set train.num_threads=1 \
  --set model.separate_mlps=false --set train.warmup_steps=100 --set train.schedule_steps=1500 --set train.keep_every=250 \
  --set train.val_every=250 --set data.augment.enabled=true --set data.augment.swap=0.5 \
  --set data.augment.keep_keypoints=[0.7,1.0] --set data.augment.flip=0.5"
A=data/aliked
DATA="--data $A/train_draw3_teacher.h5 --data $A/train_draw4_teacher.h5 --data $A/train_draw5_teacher.h5 --data data/parallax/train_teacher.h5 --data data/parallax/train_teacher.h5"
OMP_NUM_THREADS=1 samcli train $COMMON $DATA --out runs/sharp/ctrl --set train.init_weights=weights/previous/sam_aliked_r5.safetensors > runs/sharp/ctrl.log 2>&1 &
OMP_NUM_THREADS=1 samcli train $COMMON $DATA --out runs/sharp/rope_qk8 --set model.rotary=true --set model.qk_init_gain=8 \
  --set train.init_weights=runs/sharp/init_rope_qk8.safetensors > runs/sharp/rope_qk8.log 2>&1 &
wait
