# Fine-tune the shipped r6 weights three ways, equal steps, one thread each side by side (README "Descriptor noise
# and a heavier teacher"): ctrl = r6's recipe continued as it is; noise = the same with data.augment.descriptor_noise
# 0.8 (each pair's descriptors get Gaussian noise of relative norm U(0, 0.8)); teach3 = the same with teacher_weight 3.
set -e
mkdir -p runs/noise
COMMON="--config configs/cpu_aliked_parallax.yaml --val data/aliked/val.h5 --quiet --set train.num_threads=1 \
  --set model.separate_mlps=false --set model.rotary=true --set model.qk_init_gain=8 \
  --set train.init_weights=weights/sam_aliked.safetensors --set train.lr=5e-5 --set train.warmup_steps=100 \
  --set train.schedule_steps=1800 --set train.keep_every=300 --set train.val_every=300 --set data.augment.enabled=true \
  --set data.augment.swap=0.5 --set data.augment.keep_keypoints=[0.7,1.0] --set data.augment.flip=0.5"
A=data/aliked
DATA="--data $A/train_draw3_teacher.h5 --data $A/train_draw4_teacher.h5 --data $A/train_draw5_teacher.h5 --data data/parallax/train_teacher.h5 --data data/parallax/train_teacher.h5"
OMP_NUM_THREADS=1 samcli train $COMMON $DATA --out runs/noise/ctrl > runs/noise/ctrl.log 2>&1 &
OMP_NUM_THREADS=1 samcli train $COMMON $DATA --out runs/noise/noise --set data.augment.descriptor_noise=0.8 > runs/noise/noise.log 2>&1 &
OMP_NUM_THREADS=1 samcli train $COMMON $DATA --out runs/noise/teach3 --set train.teacher_weight=3.0 > runs/noise/teach3.log 2>&1 &
wait
