#!/usr/bin/env bash
# The learned-features rows of README's "Results": SAM on ALIKED against pretrained LightGlue-ALIKED and the
# NN rules on the same ALIKED keypoints. Data: README "Training" (data/aliked/{val,hard}.h5). Reports go to
# runs/eval_learned/. W: the SAM-ALIKED weights to score (default weights/sam_aliked.safetensors, the default model).
set -euo pipefail
W=${W:-weights/sam_aliked.safetensors}
R=runs/eval_learned
mkdir -p "$R"
# 1. validation pairs (held-out photos, training distribution) and hard pairs, 512 ALIKED keypoints
for split in val hard; do
  for m in nn-mutual nn-ratio lightglue xfeat-lighterglue; do
    [ "$m" = xfeat-lighterglue ] && continue  # XFeat needs its own keypoints: graf and pose rows below
    samcli eval homography --data "data/aliked/$split.h5" --matcher "$m" --out "$R/${split}_$m.json" | tail -1
  done
  samcli eval homography --data "data/aliked/$split.h5" --matcher sam --weights "$W" --out "$R/${split}_sam.json" \
      --compare "$R/${split}_nn-mutual.json" --compare "$R/${split}_nn-ratio.json" --compare "$R/${split}_lightglue.json"
done
# 2. graf1 -> graf3 with its ground truth, 1024 ALIKED keypoints (and XFeat's own for LighterGlue)
samcli eval pair assets/graf1.png assets/graf3.png --homography assets/H1to3p.xml --features aliked --weights "$W" \
    --matcher sam --matcher lightglue --matcher nn-mutual --matcher nn-ratio --out "$R/graf_aliked.json"
samcli eval pair assets/graf1.png assets/graf3.png --homography assets/H1to3p.xml --features xfeat \
    --matcher xfeat-lighterglue --matcher nn-mutual --out "$R/graf_xfeat.json"
# 3. relative pose on three rendered scenes (seeds 5, 11, 23: those of tests/test_pose.py), 512 keypoints
for s in 5 11 23; do
  D="$R/scene$s"
  [ -f "$D/synthetic/pairs_gt.txt" ] || samcli prepare synthetic-scene --out "$D" --views 9 --seed "$s" --size 480 360 >/dev/null
  for m in sam lightglue nn-mutual; do
    extra=(); [ "$m" = sam ] && extra=(--weights "$W")
    samcli eval pose --pairs "$D/synthetic/pairs_gt.txt" --image-dir "$D/synthetic/dense0/imgs" --matcher "$m" \
        --features aliked --max-keypoints 512 --out "$D/pose_$m.json" --overwrite "${extra[@]}" | tail -1
  done
  for m in sam nn-mutual; do  # the same scenes on RootSIFT keypoints (SAM-RootSIFT: weights/sam_sift.safetensors)
    extra=(); [ "$m" = sam ] && extra=(--weights weights/sam_sift.safetensors)
    samcli eval pose --pairs "$D/synthetic/pairs_gt.txt" --image-dir "$D/synthetic/dense0/imgs" --matcher "$m" \
        --features rootsift --max-keypoints 512 --out "$D/pose_rootsift_$m.json" --overwrite "${extra[@]}" | tail -1
  done
done
# 4. relative pose and depth GT matches on the 294 depth pairs of 12 held-out rendered scenes (README "Parallax
#    lever": seeds 200-211 textured with validation photos; data/parallax_val/val.h5), the stored 512 ALIKED keypoints
if [ -f data/parallax_val/val.h5 ]; then
  for m in nn-mutual lightglue; do
    samcli eval depth-pairs --data data/parallax_val/val.h5 --matcher "$m" --out "$R/depth_$m.json" | tail -2 | head -1
  done
  samcli eval depth-pairs --data data/parallax_val/val.h5 --matcher sam --weights "$W" --out "$R/depth_sam.json" \
      --compare "$R/depth_nn-mutual.json" --compare "$R/depth_lightglue.json"
fi
# 5. the pose columns of README: mean over the three scenes of the exact AUC at 5 / 10 / 20 degrees
python - "$R" <<'PY'
import json, sys
from pathlib import Path
root = Path(sys.argv[1])
for name in ("sam", "lightglue", "nn-mutual", "rootsift_sam", "rootsift_nn-mutual"):
    aucs = [json.loads((root / f"scene{s}" / f"pose_{name}.json").read_text())["summary"]["auc"] for s in (5, 11, 23)]
    print(f"pose {name}: " + " / ".join(f"{sum(a[t] for a in aucs) / len(aucs):.1f}" for t in ("5", "10", "20")))
PY
