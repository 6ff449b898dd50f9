#!/usr/bin/env bash
# Score SAM-ALIKED training candidates on three validation sets, stored order only, one table row each:
#   bash tools/eval_quick.sh NAME=WEIGHTS.safetensors [NAME=WEIGHTS ...]       (R=runs/quick by default)
# P / R / F1 and AUC@10 px on the 300 validation pairs (data/aliked/val.h5) and the 100 pairs at 1024 keypoints
# (data/kpval/val_k1024.h5), relative pose AUC@5/10/20° and GT F1 on the 294 held-out depth pairs
# (data/parallax_val/val.h5); all built by tools/make_aliked_data.sh. The quick check for models with one MLP for
# both images (the same matches in either order, README "One MLP for both images"); release candidates of other
# models go through tools/eval_candidates.sh (both orders, the 1600 px scenes). NAME=lightglue scores pretrained
# LightGlue-ALIKED instead of weights (give any value: lightglue=-). Reports are reused by NAME.
set -euo pipefail
R=${R:-runs/quick}
mkdir -p "$R"
for arg in "$@"; do
  n=${arg%%=*} w=${arg#*=}
  if [ "$n" = lightglue ]; then m=(--matcher lightglue); else m=(--weights "$w"); fi
  [ -f "$R/${n}_val.json" ] || samcli eval homography --data data/aliked/val.h5 "${m[@]}" --out "$R/${n}_val.json" >/dev/null
  [ -f "$R/${n}_k1024.json" ] || samcli eval homography --data data/kpval/val_k1024.h5 "${m[@]}" --out "$R/${n}_k1024.json" >/dev/null
  [ -f "$R/${n}_depth.json" ] || samcli eval depth-pairs --data data/parallax_val/val.h5 "${m[@]}" --out "$R/${n}_depth.json" >/dev/null
done
python - "$R" "${@%%=*}" <<'PY'
import json, sys
root, names = sys.argv[1], sys.argv[2:]
print("| candidate | val P / R / F1, AUC@10 px | 1024 kpts P / R / F1, AUC@10 px | depth pairs pose AUC@5/10/20°, GT F1 |")
print("|---|---|---|---|")
for n in names:
    v, k, d = (json.load(open(f"{root}/{n}_{s}.json"))["summary"] for s in ("val", "k1024", "depth"))
    print(f"| {n} | {v['precision']:.1f} / {v['recall']:.1f} / {v['f1']:.1f}, {v['auc@10px']:.1f} | "
          f"{k['precision']:.1f} / {k['recall']:.1f} / {k['f1']:.1f}, {k['auc@10px']:.1f} | "
          f"{d['auc']['5']:.1f} / {d['auc']['10']:.1f} / {d['auc']['20']:.1f}, {d['gt_f1']:.1f} |")
PY
