# Ablation of paper Tables 3-5 on CPU: a small SAM trained with the same budget, seed and data for each
# variant, evaluated on the validation pairs with the homography evaluation (Table 1 metrics).
# Variants and their config overrides are listed by `samcli ablation --help` (sam/eval/ablation.py).
# Prepare 256-keypoint pairs for it, e.g.
#   samcli prepare homography --images PHOTOS --out data/abl/train.h5 --num-pairs 20000 --num-keypoints 256 \
#       --val-fraction 0.05 --val-out data/abl/val.h5
budget_steps: 2000          # training steps per variant (override with --budget-steps)
variants: all               # or a list, e.g. [full, no_group_score]
eval:
  batch_size: 16
  max_pairs: null           # all validation pairs
  threshold_px: 3.0         # a match is correct below this symmetric reprojection error
  ransac: ransac
  ransac_threshold_px: 3.0
base:                       # training config, merged over sam.config.DEFAULT_CONFIG
  model:
    input_dim: 128          # SIFT / RootSIFT
    descriptor_dim: 64
    n_layers: 3
    num_heads: 2
    num_groups: 2
    sinkhorn_iterations: 50
    train_sinkhorn_iterations: 20
    nn_init: true           # start at soft mutual NN (DESIGN.md): short budgets converge
    alpha_init: 400.0       # 50 * sqrt(C): initial score = 50 x RootSIFT cosine (as configs/cpu.yaml)
    dustbin_init: 45.0
  data:
    max_train_pairs: null
    mask_padding: true      # padding keypoints exist only to stack batches: hide them from model and loss
  train:
    seed: 0
    batch_size: 8
    lr: 1.0e-3
    warmup_steps: 100
    schedule: cosine
    min_lr_ratio: 0.05
    log_every: 50
    checkpoint_every: 200
    num_threads: null
