#!/usr/bin/env bash
# Score SAM-ALIKED release candidates on the validation sets (never on the evaluation images), one table row each:
#   bash tools/eval_candidates.sh NAME=WEIGHTS.safetensors [NAME=WEIGHTS ...]      (R=runs/cand6 by default)
# Every set is scored as stored and with the two images of each pair exchanged ("swapped", tools/swap_pairs.py; README
# "Pair augmentation"): users give pairs in any order. Columns: homography F1 / AUC@10 px on 100 validation-photo pairs
# at 1024 ALIKED keypoints (data/kpval, README "Image size"), F1 / AUC@10 on the 390 validation pairs (512 keypoints),
# relative pose AUC@10 and GT F1 on the 294 held-out depth pairs (512, README "Parallax lever"), pose AUC@10 / 20 on
# the four 1600x1200 held-out scenes at 1024 keypoints and 1024 px (README "Image size"), and the mean of the F1s and
# pose AUC@10s over both orders. Pretrained LightGlue-ALIKED is scored once on the same data as the reference row
# ("lightglue"). Reports are reused by NAME, so give other weights a new NAME (or R). Data: data/kpval and
# data/hires_val (tools/eval_resize.sh renders the scenes), data/aliked/val.h5, data/parallax_val/val.h5 (README
# "Training"); the swapped copies are written on first use.
set -euo pipefail
R=${R:-runs/cand6}
mkdir -p "$R"
H=data/hires_val
source "$(dirname "$0")/candidate_helpers.sh"  # in_order, score_candidates
score() {  # name, matcher, weights ("" for lightglue)
  local n=$1 m=$2 w=$3 extra=() o data
  [ -n "$w" ] && extra=(--weights "$w")
  for o in "" _sw; do
    data=$(in_order "$o" data/kpval/val_k1024.h5)
    [ -f "$R/kp1024${o}_$n.json" ] || samcli eval homography --data "$data" --matcher "$m" --out "$R/kp1024${o}_$n.json" \
        "${extra[@]}" >/dev/null
    data=$(in_order "$o" data/aliked/val.h5)
    [ -f "$R/val${o}_$n.json" ] || samcli eval homography --data "$data" --matcher "$m" --out "$R/val${o}_$n.json" \
        "${extra[@]}" >/dev/null
    data=$(in_order "$o" data/parallax_val/val.h5)
    [ -f "$R/depth${o}_$n.json" ] || samcli eval depth-pairs --data "$data" --matcher "$m" --out "$R/depth${o}_$n.json" \
        "${extra[@]}" >/dev/null
    for s in 200 201 202 203; do
      data=$(in_order "$o" $H/scene$s/pairs_gt.txt)
      [ -f "$R/hires$s${o}_$n.json" ] || samcli eval pose --pairs "$data" --image-dir "$H/scene$s/dense0/imgs" \
          --matcher "$m" --features aliked --max-keypoints 1024 --resize 1024 --out "$R/hires$s${o}_$n.json" --overwrite \
          "${extra[@]}" >/dev/null
    done
  done
}
names=(lightglue)
score lightglue lightglue ""
score_candidates "$@"
python - "$R" "${names[@]}" <<'PY'
import json, sys
from pathlib import Path
root, names = Path(sys.argv[1]), sys.argv[2:]
s = lambda f: json.loads((root / f).read_text())["summary"]
print("| candidate | 1024 kpts F1 / AUC@10 px, stored · swapped | val F1 / AUC@10 px, stored · swapped "
      "| depth pairs pose AUC@10 / GT F1, stored · swapped | 1600 px scenes pose AUC@10 / 20, stored · swapped "
      "| mean F1 · mean pose AUC@10 |")
print("|---|---|---|---|---|---|")
for n in names:
    cells, f1s, poses = [], [], []
    for kind in ("kp1024", "val"):
        a, b = s(f"{kind}_{n}.json"), s(f"{kind}_sw_{n}.json")
        cells.append(f"{a['f1']:.1f} / {a['auc@10px']:.1f} · {b['f1']:.1f} / {b['auc@10px']:.1f}")
        f1s += [a["f1"], b["f1"]]
    a, b = s(f"depth_{n}.json"), s(f"depth_sw_{n}.json")
    cells.append(f"{a['auc']['10']:.1f} / {a['gt_f1']:.1f} · {b['auc']['10']:.1f} / {b['gt_f1']:.1f}")
    poses += [a["auc"]["10"], b["auc"]["10"]]
    hires = []
    for o in ("", "_sw"):
        auc = [s(f"hires{i}{o}_{n}.json")["auc"] for i in (200, 201, 202, 203)]
        mean = {t: sum(x[t] for x in auc) / len(auc) for t in ("10", "20")}
        hires.append(f"{mean['10']:.1f} / {mean['20']:.1f}")
        poses.append(mean["10"])
    cells.append(" · ".join(hires))
    cells.append(f"{sum(f1s) / len(f1s):.1f} · {sum(poses) / len(poses):.1f}")
    print(f"| {n} | " + " | ".join(cells) + " |")
PY
