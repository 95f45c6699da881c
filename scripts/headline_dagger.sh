#!/usr/bin/env bash
# The headline policy from scratch, in one command: nine scripted demonstrations, the start
# policy, then closed-loop relabelling (studio dagger) with weight averaging (studio average),
# through the average of the palm-weighted iterations 9 and 10 (docs/headline_run.md's best policy in its
# first draw), iteration 11 from that average, iteration 12 on twice the scenes, to iteration
# 13xs on scenes with the mannequin far along the body (which ships as
# policy/pretrained/sknet_13xs.pt; scripts/headline_finetune.sh fine-tunes it into the shipped default).
# Its draws so far ran with the demonstrator's earlier descent, over the neck; with the moved one
# (studio/teleop/scripted.py) a run is a new, unmeasured draw.
#
#   bash scripts/headline_dagger.sh [OUT_DIR]        (default runs/headline_dagger; needs
#                                                     `studio` on PATH: . .venv/bin/activate)
#
# THREADS (default 2) sets each training's torch threads (docs/headline_run.md's fourth-draw iterations 12
# and 13xs, shipped as sknet_13xs.pt, were trained with THREADS=1). Every finished step leaves a marker
# in OUT_DIR/.steps, so running it again after an interruption goes on from the step that was
# cut off (an interrupted training goes on from its last finished epoch, `studio train --resume`,
# or starts over where its episodes changed since; a cut-off rollout collection keeps what it
# recorded and records its scenes again). About 155 minutes on 2 cores.
# Runs only the steps that led to the best policy: docs/headline_run.md's iteration 5 (even split),
# 8 (training), 9 unweighted and 10 with the milder weights are side branches and left out;
# iteration 8's rollouts are recorded, since the later iterations train on them.
set -euo pipefail
OUT=${1:-runs/headline_dagger}
THREADS=${THREADS:-2}
DATA=$OUT/data
mkdir -p "$OUT/.steps"

STEP_TAG=headline
. "$(dirname "${BASH_SOURCE[0]}")/steps.sh"   # log, step, resumed, label_validation
# train NAME INIT EPOCHS [extra options]: fine-tune INIT on everything recorded so far
train() {
    local name=$1 init=$2 epochs=$3; shift 3
    resumed "$name" "$epochs" && return
    studio train --init "$init" --data "$DATA" --out "$OUT/$name" --epochs "$epochs" --lr 0.0005 \
        --threads "$THREADS" "$@"
}
# collect SEED CHECKPOINT BETA "HEIGHTS ROLLOUTS" ...: relabelled rollouts at each group of heights
# (COLLECT_OPTS: more studio dagger options)
collect() {
    local seed=$1 ckpt=$2 beta=$3; shift 3
    for group in "$@"; do
        set -- $group
        studio dagger --checkpoint "$ckpt" --data "$DATA" --bed-heights "$1" --rollouts "$2" \
            --beta "$beta" --seed "$seed" ${COLLECT_OPTS:-}
    done
}
# soup OUT CKPT CKPT: the two checkpoints' weights averaged
soup() { rm -f "$1"; studio average "$2" "$3" --out "$1"; }

step demos studio demo --episodes 9 --data "$DATA"                 # 3 per height 59/65/71
step validation_demos studio demo --episodes 3 --seed 100 --data "$DATA"
step validation_labels label_validation
# the start policy from the demonstrations alone (an interrupted one resumes, as train's do)
start_policy() {
    resumed it0 100 && return
    studio train --model sknet --data "$DATA" --out "$OUT/it0" --epochs 100 \
        --attention-temperature 0.05 --joint-horizon 10 --threads "$THREADS"
}
step it0 start_policy

prev=$OUT/it0/best.pt
# iterations 1-4 at the three training heights: number, betas, scenes per height, epochs
for it in "1 0.5,0 4 30" "2 0.5,0 4 20" "3 0 8 15" "4 0 8 12"; do
    set -- $it
    for beta in ${2//,/ }; do
        step "collect$1_beta$beta" collect $((6 + $1)) "$prev" "$beta" "59,65,71 $3"
    done
    step "it$1" train "it$1" "$prev" "$4"
    prev=$OUT/it$1/last.pt
done

TOP="71 16"; REST="59,65 4"                           # iterations 5b-7: the top bed weighted
step collect5b collect 12 "$OUT/it4/last.pt" 0 "$TOP" "$REST"
step it5b train it5b "$OUT/it4/last.pt" 10
step soup4_5b soup "$OUT/soup4_5b.pt" "$OUT/it4/last.pt" "$OUT/it5b/last.pt"
step collect6 collect 13 "$OUT/soup4_5b.pt" 0 "$TOP" "$REST"
step it6 train it6 "$OUT/soup4_5b.pt" 15
step collect7 collect 14 "$OUT/it6/last.pt" 0 "$TOP" "$REST"
step it7 train it7 "$OUT/it6/last.pt" 15
step soup6_7 soup "$OUT/soup6_7.pt" "$OUT/it6/last.pt" "$OUT/it7/last.pt"

SPLIT=("71 12" "59 8" "65 4")                          # iterations 8-11: 12, 8, 4 scenes
PALM=3,1.5,2,3,1,1.5,1,1,1,1,1,1,1,1                   # the left joints that move the palm most
PALM2=6,1.5,3,5,1,1.5,1,1,1,1,1,1,1,1
step collect8 collect 15 "$OUT/it7/last.pt" 0 "${SPLIT[@]}"
step collect9 collect 16 "$OUT/soup6_7.pt" 0 "${SPLIT[@]}"
step it9w train it9w "$OUT/soup6_7.pt" 12 --angle-channel-weights "$PALM"
step collect10 collect 17 "$OUT/it9w/last.pt" 0 "${SPLIT[@]}"
step it10s train it10s "$OUT/it9w/last.pt" 12 --angle-channel-weights "$PALM2"
step soup9_10 soup "$OUT/soup9_10.pt" "$OUT/it9w/last.pt" "$OUT/it10s/last.pt"
step collect11 collect 18 "$OUT/soup9_10.pt" 0 "${SPLIT[@]}"
step it11s train it11s "$OUT/soup9_10.pt" 12 --angle-channel-weights "$PALM2"
# iteration 12: twice the scenes, driven by iteration 11 (the fourth draw's: 177/180 at eval seed 0,
# 180/180 at seed 1)
step collect12 collect 19 "$OUT/it11s/last.pt" 0 "71 24" "59 16" "65 8"
step it12 train it12 "$OUT/it11s/last.pt" 12 --angle-channel-weights "$PALM2"
# iteration 13xs: scenes with the mannequin >= 1.5 cm along the body, the palm weights on both
# arms (the fourth draw's: 179, 176, 179, 179 of 180 at eval seeds 0-3; ships as
# policy/pretrained/sknet_13xs.pt)
PALM2S=6,1.5,3,5,1,1.5,1,6,1.5,3,5,1,1.5,1
COLLECT_OPTS="--min-along-cm 1.5" step collect13x collect 22 "$OUT/it12/last.pt" 0 "71 26" "59 17" "65 8"
step it13xs train it13xs "$OUT/it12/last.pt" 12 --angle-channel-weights "$PALM2S"
log "done: studio eval --checkpoint $OUT/it13xs/last.pt --trials 30 --json"
