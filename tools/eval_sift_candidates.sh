#!/usr/bin/env bash
# Score SAM-RootSIFT release candidates on the validation sets (never on the test pairs), one table row each:
#   bash tools/eval_sift_candidates.sh NAME=WEIGHTS.safetensors [NAME=WEIGHTS ...]      (R=runs/sift_cand by default)
# Every set as stored and with the images exchanged ("swapped", tools/candidate_helpers.sh). Columns: F1 / AUC@10 px on the
# 390 validation pairs and the 200 hard pairs of the 46 held-out photos (512 RootSIFT keypoints, data/rootsift), pose
# AUC@10 and GT F1 on the 294 held-out depth pairs (512, data/parallax_val/val_rootsift.h5), correct / all matches on
# graf1 -> graf3 and graf3 -> graf1 (1024 keypoints; a real pair, an evaluation image: report only, never choose on it),
# and the mean F1 (val + hard) and pose AUC@10 over both orders. The RootSIFT NN baselines are scored on the same data
# ("nn-mutual", "nn-ratio": mutual + ratio 0.8). Reports are reused by NAME.
# SO=1: the same sets with SIFT's sizes and orientations (data/so/: tools/make_sift_data.sh), for model.scale_ori.
set -euo pipefail
R=${R:-runs/sift_cand}
SETS=data/rootsift DEPTH=data/parallax_val/val_rootsift.h5
[ -n "${SO:-}" ] && SETS=data/so DEPTH=data/so/parallax_val.h5
mkdir -p "$R"
source "$(dirname "$0")/candidate_helpers.sh"  # in_order, score_candidates
[ -f "$R/H3to1.txt" ] || python -c "import numpy as np, sys; from sam.eval.hpatches import read_homography; \
np.savetxt(sys.argv[1], np.linalg.inv(read_homography('assets/H1to3p.xml')))" "$R/H3to1.txt"
score() {  # name, matcher, weights ("" for the baselines)
  local n=$1 m=$2 w=$3 extra=() o data set
  [ -n "$w" ] && extra=(--weights "$w")
  for o in "" _sw; do
    for set in val hard; do
      data=$(in_order "$o" $SETS/$set.h5)
      [ -f "$R/$set${o}_$n.json" ] || samcli eval homography --data "$data" --matcher "$m" --out "$R/$set${o}_$n.json" \
          "${extra[@]}" >/dev/null
    done
    data=$(in_order "$o" "$DEPTH")
    [ -f "$R/depth${o}_$n.json" ] || samcli eval depth-pairs --data "$data" --matcher "$m" --out "$R/depth${o}_$n.json" \
        "${extra[@]}" >/dev/null
  done
  [ -f "$R/graf_$n.json" ] || samcli eval pair assets/graf1.png assets/graf3.png --homography assets/H1to3p.xml \
      --matcher "$m" --features rootsift --out "$R/graf_$n.json" "${extra[@]}" >/dev/null
  [ -f "$R/graf_sw_$n.json" ] || samcli eval pair assets/graf3.png assets/graf1.png --homography "$R/H3to1.txt" \
      --matcher "$m" --features rootsift --out "$R/graf_sw_$n.json" "${extra[@]}" >/dev/null
}
names=(nn-mutual nn-ratio)
score nn-mutual nn-mutual ""
score nn-ratio nn-ratio ""
score_candidates "$@"
python - "$R" "${names[@]}" <<'PY'
import json, sys
from pathlib import Path
root, names = Path(sys.argv[1]), sys.argv[2:]
load = lambda f: json.loads((root / f).read_text())
print("| candidate | val F1 / AUC@10 px, stored · swapped | hard F1 / AUC@10 px, stored · swapped "
      "| depth pairs pose AUC@10 / GT F1, stored · swapped | graf correct / matches, 1→3 · 3→1 | mean F1 · mean pose AUC@10 |")
print("|---|---|---|---|---|---|")
for n in names:
    cells, f1s, poses = [], [], []
    for kind in ("val", "hard"):
        a, b = load(f"{kind}_{n}.json")["summary"], load(f"{kind}_sw_{n}.json")["summary"]
        cells.append(f"{a['f1']:.1f} / {a['auc@10px']:.1f} · {b['f1']:.1f} / {b['auc@10px']:.1f}")
        f1s += [a["f1"], b["f1"]]
    a, b = load(f"depth_{n}.json")["summary"], load(f"depth_sw_{n}.json")["summary"]
    cells.append(f"{a['auc']['10']:.1f} / {a['gt_f1']:.1f} · {b['auc']['10']:.1f} / {b['gt_f1']:.1f}")
    poses += [a["auc"]["10"], b["auc"]["10"]]
    g = [load(f)["rows"][0] for f in (f"graf_{n}.json", f"graf_sw_{n}.json")]
    cells.append(" · ".join(f"{r['correct']} / {r['matches']}" for r in g))
    cells.append(f"{sum(f1s) / len(f1s):.1f} · {sum(poses) / len(poses):.1f}")
    print(f"| {n} | " + " | ".join(cells) + " |")
PY
