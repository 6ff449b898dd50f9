# The paper's outdoor recipe (section 4.1): batch 2, 30 epochs, AdamW lr 1e-4, cosine, 1 epoch warm-up;
# MegaDepth images at 960x720 with 1024 keypoints (section 4.3). --data is an index of `samcli prepare megadepth`.
model:
  input_dim: 128
  descriptor_dim: 256
  n_layers: 9
  num_heads: 4
  sinkhorn_iterations: 100
data:
  format: megadepth
  megadepth:
    long_side: 960
    num_keypoints: 1024
    features: rootsift
train:
  epochs: 30
  batch_size: 2
  lr: 1.0e-4
  warmup_epochs: 1
  schedule: cosine
  val_every: 2000
