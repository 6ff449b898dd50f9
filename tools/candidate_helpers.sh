# Sourced by the candidate scripts (tools/eval_candidates.sh, tools/eval_sift_candidates.sh).
# in_order ORDER FILE: FILE as stored (ORDER "") or the path of its copy with the two images of each pair exchanged
# (ORDER _sw; tools/swap_pairs.py writes FILE_swapped.EXT once).
in_order() {
  local out="${2%.*}_swapped.${2##*.}"
  [ -z "$1" ] && { echo "$2"; return; }
  [ -f "$out" ] || python tools/swap_pairs.py "$2" "$out" >/dev/null
  echo "$out"
}
# score_candidates NAME=WEIGHTS ...: the caller's `score NAME sam WEIGHTS` for each, NAME appended to its `names`.
score_candidates() {
  local arg
  for arg in "$@"; do
    score "${arg%%=*}" sam "${arg#*=}"
    names+=("${arg%%=*}")
  done
}
