#!/usr/bin/env bash
# Choose between SAM-RootSIFT candidates and their match threshold θ on validation data only (README "SAM-RootSIFT r5"):
#   THETAS="0.2 0.3" bash tools/eval_sift_selection.sh NAME=WEIGHTS.safetensors [NAME=WEIGHTS ...]   (R=runs/sift_sel)
# Per candidate and θ: F1 / AUC@10 px on the 300 validation pairs (data/rootsift/val.h5) and the 200 hard validation pairs
# (data/rootsift_hard/hard_val.h5, held-out photos, seed 2), pose AUC@10 and GT F1 on the 294 held-out depth pairs (mean
# of both orders). The ratio test is scored on the same sets. The hard pairs of Results (seed 1) are not used here.
# SO=1: the same sets with SIFT's sizes and orientations (data/so/: tools/make_sift_data.sh), which model.scale_ori
# candidates need (the others ignore them), and 600 more hard validation pairs (data/so/hard_val2.h5, the held-out
# photos, seed 4): the choice is made on the 800 hard validation pairs pooled ("hard val 800 F1"; the bootstrap sd of
# F1 on 200 pairs is 1.8, too large to tell the candidates apart).
set -euo pipefail
R=${R:-runs/sift_sel}
VAL=data/rootsift/val.h5 HARD_VAL=data/rootsift_hard/hard_val.h5 DEPTH=data/parallax_val/val_rootsift.h5
HARD_VAL2=""
[ -n "${SO:-}" ] && VAL=data/so/val.h5 HARD_VAL=data/so/hard_val.h5 HARD_VAL2=data/so/hard_val2.h5 \
    DEPTH=data/so/parallax_val.h5
THETAS=${THETAS:-0.2}
mkdir -p "$R"
source "$(dirname "$0")/candidate_helpers.sh"  # in_order
score() {  # name, matcher, weights ("" for the ratio test), θ ("" for the ratio test)
  local n=$1 m=$2 w=$3 t=$4 extra=() o
  [ -n "$w" ] && extra=(--weights "$w" --match-threshold "$t")
  for set in val:$VAL hard_val:$HARD_VAL ${HARD_VAL2:+hard_val2:$HARD_VAL2}; do
    [ -f "$R/${set%%:*}_$n.json" ] || samcli eval homography --data "${set#*:}" --matcher "$m" \
        --out "$R/${set%%:*}_$n.json" "${extra[@]}" >/dev/null
  done
  for o in "" _sw; do
    [ -f "$R/depth${o}_$n.json" ] || samcli eval depth-pairs --data "$(in_order "$o" "$DEPTH")" \
        --matcher "$m" --out "$R/depth${o}_$n.json" "${extra[@]}" >/dev/null
  done
}
names=(nn-ratio)
score nn-ratio nn-ratio "" ""
for arg in "$@"; do
  for t in $THETAS; do
    score "${arg%%=*}_t$t" sam "${arg#*=}" "$t"
    names+=("${arg%%=*}_t$t")
  done
done
HARD_VAL2=$HARD_VAL2 python - "$R" "${names[@]}" <<'PY'
import json, os, sys
from pathlib import Path

from sam.eval.metrics import summarize

R = Path(sys.argv[1])
def report(name):
    return json.loads((R / name).read_text())
pooled = bool(os.environ["HARD_VAL2"])  # SO=1: the 600 more hard validation pairs, scored above
print("| candidate | val F1 / AUC@10 px | hard val F1 / AUC@10 px |" + (" hard val 2 F1 | hard val 800 F1 |" if pooled else "")
      + " depth pose AUC@10, GT F1 |")
print("|---|---|---|" + ("---|---|" if pooled else "") + "---|")
for n in sys.argv[2:]:
    hard = report(f"hard_val_{n}.json")
    v, h = report(f"val_{n}.json")["summary"], hard["summary"]
    d = [report(f"depth{o}_{n}.json")["summary"] for o in ("", "_sw")]
    pose = sum(x["auc"]["10"] for x in d) / 2
    f1 = sum(x["gt_f1"] for x in d) / 2
    row = f"| {n} | {v['f1']:.1f} / {v['auc@10px']:.1f} | {h['f1']:.1f} / {h['auc@10px']:.1f} |"
    if pooled:
        h2 = report(f"hard_val2_{n}.json")
        both = summarize(hard["per_pair"] + h2["per_pair"])
        row += f" {h2['summary']['f1']:.1f} | {both['f1']:.1f} |"
    print(f"{row} {pose:.1f}, {f1:.1f} |")
PY
