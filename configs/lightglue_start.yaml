# SAM on ALIKED started from pretrained LightGlue-ALIKED's transformer (README "A LightGlue start"): LightGlue's
# layer (model.layer_type sequential), its sizes (C=256, 9 layers, 4 heads, rotary), the weights written by
#   samcli lightglue-start --dustbin D --out runs/lgstart/init.safetensors
# (D calibrated on training pairs at step 0). A fine-tune: a small step size keeps the start (DESIGN.md "A teacher"),
# the teacher is the same LightGlue, the image order is augmented (the model is symmetric, so swapping only checks it).
model:
  input_dim: 128
  descriptor_dim: 256
  n_layers: 9
  num_heads: 4
  layer_type: sequential
  separate_mlps: false
  rotary: true
  num_groups: 2
  sinkhorn_iterations: 50
  train_sinkhorn_iterations: 25
  alpha_init: 1.0
  beta_init: 0.0
  match_threshold: 0.2
data:
  val_pairs: 200
  mask_padding: true
  augment:
    enabled: true
    swap: 0.5
    keep_keypoints: [0.7, 1.0]
train:
  init_weights: runs/lgstart/init.safetensors
  schedule_steps: 1500
  batch_size: 8
  lr: 2.0e-5
  warmup_steps: 50
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  teacher_weight: 1.0
  log_every: 10
  val_every: 100
  checkpoint_every: 50
  keep_every: 100
  num_threads: 1
  bf16: auto
