# Sourced by the data scripts (tools/make_aliked_data.sh, tools/make_sift_data.sh).
# scene_depth_pairs DIR TEXTURES FIRST LAST FEATURES INDEX OUT: rendered scenes FIRST..LAST (9 views of 640x480 each,
# textures from the photos in TEXTURES) in DIR, their index DIR/INDEX with a FEATURES cache (DIR/FEATURES.h5, 512
# keypoints at a long side of 640; $CACHE_FLAGS, e.g. --as-matched, added to its command), and their depth pair file
# OUT. $SCENE_FLAGS (e.g. --photometric hard) is added to the render command. Each step whose output exists is skipped.
scene_depth_pairs() {
  local d=$1 tex=$2 first=$3 last=$4 features=$5 index=$1/$6 out=$7 s
  [ -f "$out" ] && return
  for s in $(seq "$first" "$last"); do
    [ -d "$d/scene$s" ] || samcli prepare synthetic-scene --out "$d" --views 9 --seed "$s" --size 640 480 \
        --name "scene$s" --textures "$tex" ${SCENE_FLAGS:-} >/dev/null
  done
  [ -f "$index" ] || samcli prepare megadepth --root "$d" --out "$index" --pairs-per-scene 30 \
      --features-cache "$d/$features.h5" --features "$features" --num-keypoints 512 --long-side 640 ${CACHE_FLAGS:-} >/dev/null
  samcli prepare depth-pairs --index "$index" --features-cache "$d/$features.h5" --features "$features" \
      --num-keypoints 512 --long-side 640 --out "$out" >/dev/null
}
