#!/usr/bin/env bash
# Every figure of README's SAM-RootSIFT r1 tables ("Release r1" in Results): rerun with `bash tools/eval_shipped.sh` after preparing the
# data as README "Training" shows (data/homography/{val,hard}.h5). Reports go to runs/eval/.
set -euo pipefail
W=${W:-weights/previous/sam_sift_r1.safetensors}  # release r1, whose tables these are
mkdir -p runs/eval
# 1. match threshold θ chosen on the validation photos (never on the test pairs)
for t in 0.1 0.2 0.3 0.5 0.7; do
  samcli eval homography --data data/homography/val.h5 --matcher sam --weights "$W" --match-threshold "$t" \
      --out "runs/eval/val_sam_theta$t.json" | tail -2
done
samcli eval homography --data data/homography/val.h5 --matcher nn-ratio --out runs/eval/val_nn-ratio.json | tail -2
# 2. hard homography pairs of held-out photos (Table 1 layout), same keypoints for every matcher
for m in nn nn-mutual nn-ratio; do
  samcli eval homography --data data/homography/hard.h5 --matcher "$m" --out "runs/eval/hard_$m.json" | tail -2
done
samcli eval homography --data data/homography/hard.h5 --matcher sam --weights "$W" --out runs/eval/hard_sam.json \
    --compare runs/eval/hard_nn.json --compare runs/eval/hard_nn-mutual.json --compare runs/eval/hard_nn-ratio.json
# 3. a real viewpoint pair with ground truth (opencv-doc's graf1 -> graf3), 1024 RootSIFT keypoints
samcli eval pair assets/graf1.png assets/graf3.png --homography assets/H1to3p.xml --weights "$W" \
    --matcher sam --matcher nn --matcher nn-mutual --matcher nn-ratio --out runs/eval/graf.json
