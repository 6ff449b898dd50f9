#!/usr/bin/env bash
# The step-S checkpoints of two SAM-RootSIFT training arms and their uniform average as candidate weights, for
# tools/eval_sift_selection.sh (README "SAM-RootSIFT r6"):
#   R=runs/sift_r5_on S=500 ARMS="tight twins" bash tools/release_sift_arms.sh   # -> $R/tight500, $R/twins500, $R/avg500
# The average takes the second arm's config: with ARMS="twins twins_so" a model.scale_ori model whose size and
# orientation weights are half twins_so's (twins has them at zero). SO=1: the data/so/ files (tools/make_sift_data.sh).
set -euo pipefail
R=${R:?run directory of tools/arms_sift_hard.sh}
S=${S:?step}
read -r A B <<< "${ARMS:-tight twins}"
SS=$(printf %07d "$S")
DATA="data/split/train_rootsift.h5, data/rootsift/train.h5 (6000), data/parallax/train_rootsift.h5 (985 depth pairs); arms as in tools/arms_sift_hard.sh"
[ -n "${SO:-}" ] && DATA="data/so/split_train.h5 (850), data/so/train.h5 (3000; arm twins_so_fresh: data/so/train_s6.h5, 3000 fresh pairs), data/so/parallax_train.h5 (985 depth pairs), with sizes and orientations (tools/make_sift_data.sh on a fresh machine, tools/make_sift_scale_ori_data.sh before); arms as in tools/arms_sift_hard.sh"
common=(--match-threshold 0.2 --threshold-from "r5's (0.2), candidate" --data "$DATA")
for a in $A $B; do
  python tools/release_weights.py "$R/$a/checkpoint_step$SS.safetensors" --out "$R/$a$S.safetensors" "${common[@]}" \
    --recipe "candidate: step $S of tools/arms_sift_hard.sh arm $a ($R)"
done
python tools/release_weights.py "$R/$B/checkpoint_step$SS.safetensors" --average-with "$R/$A/checkpoint_step$SS.safetensors" \
  --out "$R/avg$S.safetensors" "${common[@]}" --recipe "candidate: uniform average of arms $A and $B at step $S ($R)"
