#!/bin/bash
# Training throughput of the SAM-RootSIFT fine-tune recipe (configs/cpu_sift_aug.yaml: keep_keypoints [0.7, 1]) in
# samcli train itself, 2 threads, one run after the other: fp32, bf16 with any kept count (keep_multiple 1, the
# draws before 2026-12-18) and bf16 with counts rounded to multiples of 32 (the default). Pairs/s: the median of
# metrics.jsonl after the first 20 steps. README "Training throughput". Needs data/homography/{train,val}.h5.
set -euo pipefail
OUT=${OUT:-runs/keep_multiple}
STEPS=${STEPS:-150}
mkdir -p "$OUT"
run() {  # name, extra --set options
  local name=$1; shift
  samcli train --config configs/cpu_sift_aug.yaml --data data/homography/train.h5 --val data/homography/val.h5 \
    --out "$OUT/$name" --quiet --overwrite --max-steps "$STEPS" --set train.init_weights=weights/previous/sam_sift_r2.safetensors \
    --set train.num_threads=2 --set train.val_every=100000 --set data.val_pairs=16 "$@"
  python - "$OUT/$name/metrics.jsonl" "$name" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
speeds = [r["pairs_per_s"] for r in rows if "pairs_per_s" in r and r["step"] > 20]
print(f"{sys.argv[2]}: {statistics.median(speeds):.2f} pairs/s (median of {len(speeds)} logs)")
PY
}
run fp32 --set train.bf16=false
run bf16_any_count --set train.bf16=true --set data.augment.keep_multiple=1
run bf16_multiple32 --set train.bf16=true --set data.augment.keep_multiple=32
