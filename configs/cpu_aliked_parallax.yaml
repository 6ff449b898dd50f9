# Stage 4 of SAM-ALIKED (README, "SAM on ALIKED"): the stage-3 recipe (teacher_weight 1.0) fine-tuned from the
# shipped weights on homography pairs plus depth pairs of rendered scenes (`samcli prepare depth-pairs`, labelled
# by `samcli prepare teacher`): train --data data/aliked/train_teacher.h5 --data data/parallax/train_teacher.h5.
# The lever comparison in README trains the same config on the homography pairs alone.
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
  dustbin_init: 33.0
data:
  val_pairs: 200
  mask_padding: true
train:
  init_weights: weights/previous/sam_aliked_r3.safetensors  # the release these fine-tunes started from: git show 35e5404:weights/previous/sam_aliked_r3.safetensors > weights/previous/sam_aliked_r3.safetensors
  epochs: 10
  schedule_steps: 4000
  batch_size: 8
  lr: 5.0e-5
  warmup_steps: 100
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  teacher_weight: 1.0
  log_every: 10
  val_every: 200
  checkpoint_every: 100
  num_threads: 2
  bf16: auto
