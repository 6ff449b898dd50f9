# Stage 3 of SAM-RootSIFT (README, "SAM-RootSIFT"): the CPU recipe's model fine-tuned from the shipped stage-1/2
# average on fresh homography pairs of the 180 training photos plus RootSIFT depth pairs of the 80 rendered
# training scenes, with pair augmentation (both image orders, keypoint subsets, flips; README "Pair augmentation"):
#   samcli train --config configs/cpu_sift_aug.yaml --data data/rootsift/train.h5 \
#       --data data/parallax/train_rootsift.h5 --data data/parallax2/train_rootsift.h5 --val data/rootsift/val.h5
# No teacher: pretrained LightGlue has no RootSIFT weights here; both kinds of pairs have exact ground truth.
model:
  input_dim: 128
  descriptor_dim: 128
  n_layers: 4
  num_heads: 4
  num_groups: 2
  sinkhorn_iterations: 50
  train_sinkhorn_iterations: 25
  nn_init: true
  alpha_init: 566.0
  dustbin_init: 45.0
data:
  val_pairs: 200
  mask_padding: true
  augment:
    enabled: true
    swap: 0.5
    keep_keypoints: [0.7, 1.0]
    flip: 0.5
train:
  init_weights: weights/previous/sam_sift_r1.safetensors  # the release this fine-tune started from (the stage-1/2 average): git show 35e5404:weights/previous/sam_sift_r1.safetensors > weights/previous/sam_sift_r1.safetensors
  epochs: 10
  schedule_steps: 2000
  batch_size: 8
  lr: 2.0e-4
  warmup_steps: 100
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  log_every: 10
  val_every: 250
  checkpoint_every: 100
  keep_every: 250
  num_threads: 1
  bf16: auto
