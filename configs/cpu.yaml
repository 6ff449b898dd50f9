# The CPU recipe: the matcher that trains best in under 2 hours on a 2-core machine (see README,
# "Training on a CPU"). A narrower, shallower SAM (C=128, 4 layers) at the paper's 512 keypoints, started
# at nearest-neighbour quality (nn_init with RootSIFT-calibrated score scale and dustbin) so that the
# budget is spent improving on NN, a higher learning rate with warm-up, and fewer Sinkhorn iterations
# in training than at inference.
model:
  input_dim: 128
  descriptor_dim: 128
  n_layers: 4
  num_heads: 4
  num_groups: 2
  sinkhorn_iterations: 50
  train_sinkhorn_iterations: 25
  nn_init: true
  alpha_init: 566.0       # 50 * sqrt(C): the initial score is 50 x the descriptor cosine
  dustbin_init: 45.0      # 50 x 0.9: RootSIFT cosine between true matches (~0.97) and best wrong (~0.88)
data:
  val_pairs: 200
  mask_padding: false     # as the shipped run; evaluation masks padding keypoints (see README)
train:
  epochs: 3
  schedule_steps: 2000
  batch_size: 8
  lr: 5.0e-4
  warmup_steps: 150
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  log_every: 10
  val_every: 250
  checkpoint_every: 50
  num_threads: 2
