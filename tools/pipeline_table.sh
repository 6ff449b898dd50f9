#!/usr/bin/env bash
# docs/pipeline.md's tables: a rendered scene with known poses (12 views, procedural textures: the same images on
# every machine), reconstructed with SAM (the shipped default), pretrained LightGlue-ALIKED and the RootSIFT ratio
# test on the same exhaustive pairs; then SAM's features + matches on a local Ray cluster of 1 and of 2 workers
# (RAY_* below: a smaller job, timed back to back); tools/pose_error.py prints the table.
#   bash tools/pipeline_table.sh [OUT]      (OUT default runs/pipeline; ~45 min on a 2-core machine)
set -euo pipefail
D=${1:-runs/pipeline}
RAY_PAIRS=${RAY_PAIRS:-"--pairs-mode sequential --window 3"}
RAY_KEYPOINTS=${RAY_KEYPOINTS:-1024}
mkdir -p "$D"
[ -d "$D/scene/synthetic" ] || samcli prepare synthetic-scene --out "$D/scene" --views 12 --textures procedural --seed 0
IMGS=$D/scene/synthetic/dense0/imgs
# one camera: the rendered views share one (unknown to COLMAP: it starts from 1.2 x the long side and refines it)
common=(--camera-mode single --device cpu)
samcli reconstruct "$IMGS" "$D/sam" "${common[@]}"
samcli reconstruct "$IMGS" "$D/lightglue" --matcher lightglue "${common[@]}"
samcli reconstruct "$IMGS" "$D/sift" --matcher nn-ratio --features rootsift "${common[@]}"
uptime
for n in 1 2; do
  rm -rf "$D/sam_ray$n"
  # shellcheck disable=SC2086
  samcli reconstruct "$IMGS" "$D/sam_ray$n" "${common[@]}" $RAY_PAIRS --max-keypoints "$RAY_KEYPOINTS" \
    --ray local --ray-workers "$n" --ray-threads 1
done
uptime
python tools/pose_error.py "$D/scene/synthetic" "SAM=$D/sam" "LightGlue=$D/lightglue" "SIFT ratio test=$D/sift" \
  "SAM, Ray 1 worker=$D/sam_ray1" "SAM, Ray 2 workers=$D/sam_ray2" --json "$D/pose_error.json"

# A smaller, harder scene (tests/test_reconstruct.py's): 6 views at 400 x 300, each box wearing one texture, 1,024
# keypoints; SAM on RootSIFT (the shipped sam_sift) against the ratio test on the same keypoints.
[ -d "$D/small/synthetic" ] || samcli prepare synthetic-scene --out "$D/small" --views 6 --size 400 300 \
  --textures procedural --seed 1
S=$D/small/synthetic/dense0/imgs
small=(--max-keypoints 1024 "${common[@]}")
samcli reconstruct "$S" "$D/small_sam" "${small[@]}"
samcli reconstruct "$S" "$D/small_lightglue" --matcher lightglue "${small[@]}"
samcli reconstruct "$S" "$D/small_sam_sift" --weights sam_sift "${small[@]}"
samcli reconstruct "$S" "$D/small_sift" --matcher nn-ratio --features rootsift "${small[@]}"
python tools/pose_error.py "$D/small/synthetic" "SAM=$D/small_sam" "LightGlue=$D/small_lightglue" \
  "SAM on RootSIFT=$D/small_sam_sift" "SIFT ratio test=$D/small_sift" --json "$D/pose_error_small.json"
