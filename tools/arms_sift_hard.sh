#!/usr/bin/env bash
# SAM-RootSIFT r3 trained on, for the same wall time, one thread each side by side (README "SAM-RootSIFT r4"):
#   base  r3's data (850 split pairs, 6,000 fresh pairs, 985 RootSIFT depth pairs), r3's stage-B recipe at lr 3e-5
#   hard  the same + 3,000 pairs of the training photos at the hard preset (photometric 1.0 instead of the train
#         preset's 0.7: the one sampler setting in which the hard pairs differ from the training pairs)
#   tight base's data, its homography pairs relabelled without the ignore band (unmatched beyond 3 px instead of
#         5 px, data.ground_truth_px): a match 3-5 px off, which the evaluation counts as wrong, is penalised
#   twins tight's labels with co-located keypoints (SIFT's orientation twins, 40 % of them) paired by descriptor
#         instead of by index (data.ground_truth_ties=descriptor): 7 % of tight's positives join a keypoint to the
#         twin whose descriptor is not the look-alike, and 6 % of the keypoints (twins not paired) are ignored
#   twins_lr twins at lr 1e-4 (60 warm-up steps) instead of 3e-5: in-loop F1 stayed flat for r6's 500 steps at 3e-5
#   twins_so twins with SIFT's keypoint sizes and orientations as inputs (model.scale_ori), their new weights at
#         30 x lr (train.lr_scaling); needs data/so/ (SO=1 reads it: tools/make_sift_data.sh)
#   twins_so_lr twins_so at lr 1e-4 (60 warm-up steps), its new weights at 10 x lr (1e-3, as twins_so's 9e-4)
#   twins_so_fresh twins_so with data/so/train.h5 replaced by 3,000 fresh pairs of the same photos (seed 6):
#         samcli prepare homography --images data/train_photos --features rootsift --out data/so/train_s6.h5 \
#             --num-pairs 3000 --seed 6 --workers 2                     # 7 minutes
#   twins_so_more twins_so with those 3,000 fresh pairs added to data/so/train.h5 (7,835 pairs, a larger data budget)
#   twins_so_hardp twins_so with 3,000 hard-preset pairs (photometric 1.0) of the training photos added instead:
#         samcli prepare homography --images data/train_photos --features rootsift --preset hard \
#             --out data/so/train_hard.h5 --num-pairs 3000 --seed 7 --workers 2         # 7 minutes
#   twins_so_sparse twins_so_more with keypoint subsets of 40-100 % instead of 70-100 % (data.augment.keep_keypoints):
#         the held-out photos' pairs have 276-298 real keypoints per image and 47-54 GT matches, the training
#         photos' 380 and 92 (tools/keypoint_counts.py); kept fractions f0, f1 ~ U(0.4, 1) leave 0.7 x 380 = 266
#         keypoints and E[f0 f1] = 0.49 x 92 = 45 GT matches (70-100 %: 323 and 66)
# SEED (train.seed, default 0) sets the batch order: a round that starts where the last one stopped, on the same
# data and seed, replays the last round's first batches.
# They start from INIT (default r3, weights/previous/sam_sift_r3.safetensors, for r4); in-loop validation on the split's 150 held-out pairs.
#   bash tools/arms_sift_hard.sh                      # both arms (r4: both stopped at step 350, 75 min)
#   ARMS=hard THREADS=2 bash tools/arms_sift_hard.sh --resume   # one arm on both cores, from its last checkpoint
#   INIT=weights/sam_sift.safetensors R=runs/sift_r4_on ARMS="base tight" STEPS=500 bash tools/arms_sift_hard.sh
#                                                     # r4 trained on, with and without the ignore band (r5:
#                                                     # both arms ran the 500 steps, 86 min; tight released)
#   INIT=weights/sam_sift.safetensors R=runs/sift_r5_on ARMS="tight twins" STEPS=600 bash tools/arms_sift_hard.sh
#                                                     # r5 trained on, twins paired by index or by descriptor
#                                                     # (r6: both stopped at step 500, 92 min; twins released)
#   INIT=weights/sam_sift.safetensors R=runs/sift_r6_on ARMS="twins twins_lr" STEPS=500 bash tools/arms_sift_hard.sh
#                                                     # r6 trained on at two step sizes (stopped at step 50
#                                                     # for the next one: not measured)
#   SO=1 INIT=weights/sam_sift.safetensors R=runs/sift_r6_so ARMS="twins twins_so" STEPS=500 bash tools/arms_sift_hard.sh
#                                                     # r6 trained on with and without sizes and orientations
#                                                     # (both stopped at step 350, 78 min; lever adopted, no release)
#   SO=1 INIT=weights/candidates/sam_sift_scale_ori_350.safetensors R=runs/sift_so_on ARMS="twins_so twins_so_lr" \
#       STEPS=400 bash tools/arms_sift_hard.sh        # twins_so trained on at two step sizes (data of make_sift_data.sh)
#   SO=1 SEED=1 INIT=weights/sam_sift.safetensors R=runs/sift_r7_on ARMS="twins_so twins_so_fresh" STEPS=400 \
#       bash tools/arms_sift_hard.sh                  # r7 trained on, in a new batch order, on its data or fresh pairs
#   SO=1 SEED=2 THREADS=2 INIT=weights/sam_sift.safetensors R=runs/sift_r7_more ARMS=twins_so_more STEPS=450 \
#       bash tools/arms_sift_hard.sh                  # r7 trained on over 7,835 pairs, both cores
#   (the same with ARMS=twins_so_hardp, R=runs/sift_r7_hardp: its equal-time rival, hard-preset pairs added instead;
#   and with ARMS=twins_so_sparse, R=runs/sift_r7_sparse: sparser keypoint subsets)
# Data of the hard arm (6 min on both cores) and the hard validation pairs used to choose between the arms (the
# held-out photos, seed 2; the hard pairs of Results are seed 1):
#   samcli prepare homography --images data/train_photos --features rootsift --preset hard \
#       --out data/rootsift_hard/train.h5 --num-pairs 3000 --seed 7 --workers 2
#   samcli prepare homography --images data/val_photos --features rootsift --preset hard \
#       --out data/rootsift_hard/hard_val.h5 --num-pairs 200 --seed 2 --workers 2
set -e
R=${R:-runs/sift_hard_arms}
INIT=${INIT:-weights/previous/sam_sift_r3.safetensors}
mkdir -p $R
ARMS=${ARMS:-"base hard"}
THREADS=${THREADS:-1}
STEPS=${STEPS:-600}
DATA="--data data/split/train_rootsift.h5 --data data/rootsift/train.h5 --data data/parallax/train_rootsift.h5"
VAL=data/split/val_rootsift.h5
if [ -n "${SO:-}" ]; then  # the same pairs with sizes and orientations (tools/make_sift_scale_ori_data.sh)
  DATA="--data data/so/split_train.h5 --data data/so/train.h5 --data data/so/parallax_train.h5"
  VAL=data/so/split_val.h5
fi
COMMON="--config configs/lightglue_start.yaml --val $VAL --quiet --set train.num_threads=$THREADS \
  --set data.val_pairs=150 --set train.teacher_weight=0 --set train.val_every=50 --set train.keep_every=50 \
  --set train.checkpoint_every=25 --set train.init_weights=$INIT --set train.lr=3e-5 --set train.seed=${SEED:-0} \
  --set train.warmup_steps=30 --set train.schedule_steps=$STEPS --set train.max_steps=$STEPS"
twins_so="--set data.ground_truth_px=[3,3] --set data.ground_truth_ties=descriptor --set model.scale_ori=true \
  --set train.lr_scaling=[[30,[scale_ori]]]"
twins_so_more="$twins_so --data data/so/train_s6.h5"
run_arm() {
  local data=$DATA
  case $1 in
    base) extra="" ;;
    hard) extra="--data data/rootsift_hard/train.h5" ;;
    tight) extra="--set data.ground_truth_px=[3,3]" ;;
    twins) extra="--set data.ground_truth_px=[3,3] --set data.ground_truth_ties=descriptor" ;;
    twins_lr) extra="--set data.ground_truth_px=[3,3] --set data.ground_truth_ties=descriptor --set train.lr=1e-4 \
      --set train.warmup_steps=60" ;;
    twins_so) extra=$twins_so ;;
    twins_so_lr) extra="--set data.ground_truth_px=[3,3] --set data.ground_truth_ties=descriptor --set model.scale_ori=true \
      --set train.lr=1e-4 --set train.warmup_steps=60 --set train.lr_scaling=[[10,[scale_ori]]]" ;;
    twins_so_fresh) extra=$twins_so data=${DATA/data\/so\/train.h5/data\/so\/train_s6.h5} ;;
    twins_so_more) extra=$twins_so_more ;;
    twins_so_hardp) extra="$twins_so --data data/so/train_hard.h5" ;;
    twins_so_sparse) extra="$twins_so_more --set data.augment.keep_keypoints=[0.4,1.0]" ;;
    *) echo "unknown arm $1 (base, hard, tight, twins, twins_lr, twins_so, twins_so_lr, twins_so_fresh, twins_so_more, twins_so_hardp, twins_so_sparse)" >&2; exit 2 ;;
  esac
  # shellcheck disable=SC2086
  OMP_NUM_THREADS=$THREADS samcli train $COMMON $data $extra --out $R/$1 "${@:2}" > $R/$1.log 2>&1
}
for arm in $ARMS; do run_arm "$arm" "$@" & done
wait
