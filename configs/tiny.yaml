# Smoke tests: a model that runs a step in well under a second.
model:
  input_dim: 128
  descriptor_dim: 32
  n_layers: 1
  num_heads: 2
  sinkhorn_iterations: 10
data:
  val_pairs: 8
train:
  epochs: 1
  batch_size: 2
  lr: 1.0e-3
  warmup_steps: 2
  log_every: 1
  val_every: 5
  checkpoint_every: 2
