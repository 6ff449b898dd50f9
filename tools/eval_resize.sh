#!/usr/bin/env bash
# Which extraction size to match large images at: relative pose on rendered scenes of 1600x1200 pixels (seeds
# 200-203, textured with the 46 validation photos only), 1024 ALIKED keypoints, SAM-ALIKED and LightGlue, with
# the images' long side at their original size (0), 1024 and 640 pixels; then 2048 keypoints at 1024 pixels.
# Reports: runs/eval_resize/ (R=...). RUNS="SIZE:KEYPOINTS:TAG ..." runs a subset, W=... other SAM weights.
set -euo pipefail
D=${D:-data/hires_val}
R=${R:-runs/eval_resize}
mkdir -p "$R"
for s in 200 201 202 203; do
  [ -f "$D/scene$s/pairs_gt.txt" ] || samcli prepare synthetic-scene --out "$D" --views 9 --seed "$s" --size 1600 1200 \
      --name "scene$s" --textures data/val_photos >/dev/null
done
# long side:keypoints:report suffix (the suffixes are those of the reports behind README's table)
RUNS=${RUNS:-"0:1024:0 1024:1024:1024 640:1024:640 1024:2048:1024_k2048"}
W=${W:-weights/sam_aliked.safetensors}
for run in $RUNS; do
  IFS=: read -r size k tag <<< "$run"
  for m in sam lightglue; do
    weights=(); [ "$m" = sam ] && weights=(--weights "$W")
    for s in 200 201 202 203; do
      samcli eval pose --pairs "$D/scene$s/pairs_gt.txt" --image-dir "$D/scene$s/dense0/imgs" --matcher "$m" \
          --features aliked --max-keypoints "$k" "${weights[@]}" --resize "$size" --out "$R/scene${s}_${m}_$tag.json" --overwrite | tail -1
    done
  done
done
python - "$R" <<'PY'
import json, sys
from pathlib import Path
root = Path(sys.argv[1])
for tag, label in (("0", "original"), ("1024", "1024"), ("640", "640"), ("1024_k2048", "1024, 2048 keypoints,")):
    for m in ("sam", "lightglue"):
        if not (root / f"scene200_{m}_{tag}.json").exists():
            continue
        aucs = [json.loads((root / f"scene{s}_{m}_{tag}.json").read_text())["summary"]["auc"] for s in (200, 201, 202, 203)]
        print(f"long side {label} {m}: pose AUC@5/10/20 " + " / ".join(f"{sum(a[t] for a in aucs) / len(aucs):.1f}" for t in ("5", "10", "20")))
PY
