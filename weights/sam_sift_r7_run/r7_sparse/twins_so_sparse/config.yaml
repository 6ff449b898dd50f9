model:
  input_dim: 128
  descriptor_dim: 256
  n_layers: 9
  num_heads: 4
  num_groups: 2
  match_threshold: 0.2
  sinkhorn_iterations: 50
  train_sinkhorn_iterations: 25
  sinkhorn_tol: 0.0
  bidirectional: false
  fast_inference: true
  sinkhorn_mode: exp
  inference_dtype: auto
  train_sinkhorn_mode: exp
  train_cross_attention: flash
  keypoint_norm: 0.7
  scale_ori: true
  rotary: true
  rotary_init_std: 1.4
  layer_type: sequential
  adaptive_heads: false
  depth_confidence: -1.0
  width_confidence: -1.0
  group_token: selection
  pre_attention: true
  spatial_mlp: true
  channel_mlp: true
  hard_assignment: true
  group_score: true
  separate_mlps: false
  gumbel_tau: 1.0
  alpha_init: 1.0
  beta_init: 0.0
  dustbin_init: 1.0
  nn_init: false
  qk_init_gain: 0.0
  lambda_group: 1.0
  deep_supervision: false
data:
  train:
  - data/so/split_train.h5
  - data/so/train.h5
  - data/so/parallax_train.h5
  - data/so/train_s6.h5
  val: data/so/split_val.h5
  max_train_pairs: null
  val_pairs: 150
  ground_truth_px:
  - 3
  - 3
  ground_truth_ties: descriptor
  mask_padding: true
  batch_by_part: false
  recombine:
    enabled: false
    min_overlap: 0.25
    max_scale_change: 2.2
  augment:
    enabled: true
    swap: 0.5
    keep_keypoints:
    - 0.4
    - 1.0
    keep_multiple: 32
    flip: 0.0
    descriptor_noise: 0.0
  format: pairs
  megadepth:
    root: null
    long_side: 960
    num_keypoints: 1024
    features: rootsift
    cache: null
    superpoint_weights: null
train:
  seed: 2
  init_weights: weights/sam_sift.safetensors
  freeze: []
  epochs: 10
  max_steps: 450
  schedule_steps: 450
  batch_size: 8
  optimizer: adamw
  lr: 3.0e-05
  lr_scaling:
  - - 30
    - - scale_ori
  weight_decay: 0.01
  warmup_epochs: 1.0
  warmup_steps: 30
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  teacher_weight: 0
  log_every: 10
  val_every: 50
  checkpoint_every: 25
  keep_every: 50
  num_threads: 2
  bf16: auto
  compile: false
  device: auto
  log_samples: false
