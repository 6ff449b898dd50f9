# SAM-RootSIFT started from pretrained LightGlue-ALIKED's transformer (README "A LightGlue start for RootSIFT"): the
# allowed wheels ship no LightGlue for SIFT, but ALIKED's descriptors are 128-d as RootSIFT's are, so LightGlue-ALIKED's
# transformer takes RootSIFT through its input projection and is fine-tuned on RootSIFT pairs (ground truth only, no
# teacher: LightGlue-ALIKED cannot label RootSIFT keypoints). Full fine-tune, lr 5e-5 (the input projection has a new
# descriptor to fit), 30 warm-up steps, 400-step cosine, one thread.
set -e
mkdir -p runs/siftstart
[ -f runs/siftstart/init.safetensors ] || python tools/lightglue_start.py --features rootsift --dustbin 12 \
    --out runs/siftstart/init.safetensors
OMP_NUM_THREADS=1 samcli train --config configs/lightglue_start.yaml --data data/split/train_rootsift.h5 \
  --val data/split/val_rootsift.h5 --out runs/siftstart/full --quiet --set train.num_threads=1 \
  --set train.init_weights=runs/siftstart/init.safetensors --set train.teacher_weight=0 --set train.lr=5e-5 \
  --set train.schedule_steps=400 --set train.warmup_steps=30 --set data.val_pairs=100 --set train.val_every=50 \
  --set train.keep_every=50 "$@" > runs/siftstart/full.log 2>&1
