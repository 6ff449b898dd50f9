# The paper's homography recipe (section 4.1): paper-size model, AdamW lr 1e-4, batch 8,
# cosine decay with 1 epoch of linear warm-up, 10 epochs. Meant for a GPU.
model:
  input_dim: 128            # SIFT / RootSIFT (256 for SuperPoint)
  descriptor_dim: 256
  n_layers: 9
  num_heads: 4
  num_groups: 2
  sinkhorn_iterations: 100
  train_sinkhorn_iterations: 100
train:
  epochs: 10
  batch_size: 8
  lr: 1.0e-4
  warmup_epochs: 1
  schedule: cosine
  val_every: 1000
