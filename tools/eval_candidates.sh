#!/usr/bin/env bash
# Score SAM-ALIKED release candidates on the validation sets (never on the evaluation images), one table row each:
#   bash tools/eval_candidates.sh NAME=WEIGHTS.safetensors [NAME=WEIGHTS ...]      (R=runs/cand5 by default)
# Columns: homography P / R / F1 and AUC@10 px on 100 validation-photo pairs at 1024 and at 2048 ALIKED keypoints
# (data/kpval, README "Image size"), F1 / AUC@10 on the 390 validation pairs (512 keypoints), relative pose
# AUC@5/10/20 and GT F1 on the 294 held-out depth pairs (512, README "Parallax lever"), pose AUC@5/10/20 on the
# four 1600x1200 held-out scenes at 1024 keypoints and 1024 px (README "Image size"). Pretrained LightGlue-ALIKED
# is scored once on the same data as the reference row ("lightglue"). Reports are reused by NAME, so give other
# weights a new NAME (or R). Data: data/kpval and data/hires_val (tools/eval_resize.sh renders the scenes),
# data/aliked/val.h5, data/parallax_val/val.h5 (README "Training").
set -euo pipefail
R=${R:-runs/cand5}
mkdir -p "$R"
H=data/hires_val
score() {  # name, matcher, weights ("" for lightglue)
  local n=$1 m=$2 w=$3 extra=()
  [ -n "$w" ] && extra=(--weights "$w")
  for k in 1024 2048; do
    [ -f "$R/kp${k}_$n.json" ] || samcli eval homography --data "data/kpval/val_k$k.h5" --matcher "$m" \
        --out "$R/kp${k}_$n.json" "${extra[@]}" >/dev/null
  done
  [ -f "$R/val_$n.json" ] || samcli eval homography --data data/aliked/val.h5 --matcher "$m" --out "$R/val_$n.json" \
      "${extra[@]}" >/dev/null
  [ -f "$R/depth_$n.json" ] || samcli eval depth-pairs --data data/parallax_val/val.h5 --matcher "$m" \
      --out "$R/depth_$n.json" "${extra[@]}" >/dev/null
  for s in 200 201 202 203; do
    [ -f "$R/hires${s}_$n.json" ] || samcli eval pose --pairs "$H/scene$s/pairs_gt.txt" --image-dir "$H/scene$s/dense0/imgs" \
        --matcher "$m" --features aliked --max-keypoints 1024 --resize 1024 --out "$R/hires${s}_$n.json" --overwrite \
        "${extra[@]}" >/dev/null
  done
}
names=(lightglue)
score lightglue lightglue ""
for arg in "$@"; do
  score "${arg%%=*}" sam "${arg#*=}"
  names+=("${arg%%=*}")
done
python - "$R" "${names[@]}" <<'PY'
import json, sys
from pathlib import Path
root, names = Path(sys.argv[1]), sys.argv[2:]
s = lambda f: json.loads((root / f).read_text())["summary"]
print("| candidate | 1024 kpts P / R / F1, AUC@10 | 2048 kpts F1, AUC@10 | val F1 / AUC@10 | depth pose AUC@5/10/20, GT F1 "
      "| 1600 px scenes pose AUC@5/10/20 |")
print("|---|---|---|---|---|---|")
for n in names:
    k1, k2, v, d = s(f"kp1024_{n}.json"), s(f"kp2048_{n}.json"), s(f"val_{n}.json"), s(f"depth_{n}.json")
    hi = [s(f"hires{i}_{n}.json")["auc"] for i in (200, 201, 202, 203)]
    hi = " / ".join(f"{sum(a[t] for a in hi) / len(hi):.1f}" for t in ("5", "10", "20"))
    print(f"| {n} | {k1['precision']:.1f} / {k1['recall']:.1f} / {k1['f1']:.1f}, {k1['auc@10px']:.1f} "
          f"| {k2['f1']:.1f}, {k2['auc@10px']:.1f} | {v['f1']:.1f} / {v['auc@10px']:.1f} "
          f"| {d['auc']['5']:.1f} / {d['auc']['10']:.1f} / {d['auc']['20']:.1f}, {d['gt_f1']:.1f} | {hi} |")
PY
