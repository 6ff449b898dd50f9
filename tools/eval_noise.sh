#!/usr/bin/env bash
# Score the arms of tools/arms_noise.sh at step S (default 1800) against r6 (README "Descriptor noise and a heavier
# teacher"): each released at θ 0.2, then the three validation sets (tools/eval_quick.sh), the 200 hard pairs and graf.
set -euo pipefail
S=${S:-1800}
R=${R:-runs/noise/quick}
mkdir -p "$R"
args=(shipped_r6=weights/sam_aliked.safetensors)
for arm in ctrl noise teach3; do
  w="$R/${arm}_$S.safetensors"
  ck=runs/noise/$arm/checkpoint_step$(printf %07d "$S").safetensors
  [ -f "$w" ] || python tools/release_weights.py "$ck" --out "$w" --match-threshold 0.2 --threshold-from "r6's θ" \
      --recipe "tools/arms_noise.sh arm $arm, step $S, from r6" --data "data/aliked/train_draw{3,4,5}_teacher.h5, data/parallax/train_teacher.h5 x2"
  args+=("${arm}_$S=$w")
done
bash tools/eval_quick.sh "${args[@]}"
for a in "${args[@]}"; do
  n=${a%%=*} w=${a#*=}
  [ -f "$R/${n}_hard.json" ] || samcli eval homography --data data/aliked/hard.h5 --weights "$w" --out "$R/${n}_hard.json" | tail -1
  [ -f "$R/${n}_graf.json" ] || samcli eval pair assets/graf1.png assets/graf3.png --homography assets/H1to3p.xml \
      --features aliked --weights "$w" --matcher sam --out "$R/${n}_graf.json" | tail -2
done
