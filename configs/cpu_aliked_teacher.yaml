# Stage 3 of the shipped SAM-ALIKED (README, "SAM on ALIKED"): configs/cpu_aliked.yaml plus distillation from
# pretrained LightGlue-ALIKED (train.teacher_weight 1.0: KL(teacher || SAM) over every real keypoint's row and
# column, labels from `samcli prepare teacher`), adopted after the equal-compute comparison in README (val F1 at
# step 800: 66.9 with the teacher, 64.3 without, 62.0 on recombined views). Started from stage 2's best checkpoint
# (train.init_weights), one cosine decay over the run.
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
  epochs: 10
  schedule_steps: 4000
  batch_size: 8
  lr: 1.0e-4
  warmup_steps: 20
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  teacher_weight: 1.0
  log_every: 10
  val_every: 250
  checkpoint_every: 100
  num_threads: 2
  bf16: auto
