#!/usr/bin/env bash
# The shipped policy from iteration 13xs (policy/pretrained/sknet_13xs.pt, the last training of
# scripts/headline_dagger.sh's fourth draw): two rounds of the same DAgger step. Each round drives
# its start policy over fresh scenes at the training heights with the right arm's torque lead,
# has the scripted demonstrator (its descent passing the upper back with more room:
# studio/teleop/scripted.py, VIA_X_OFFSET_M and HOVER_X_OFFSET_M) relabel them, then trains the
# start policy 6 epochs on them, held near its weights (--anchor-weight 0.05). Round 1 starts from
# 13xs (OUT_DIR/ft1: policy/pretrained/sknet_ft1.pt), round 2 from round 1 on its own rollouts of
# the same scenes (OUT_DIR/ft2: the shipped policy/pretrained/sknet_dagger.pt).
#
#   bash scripts/headline_finetune.sh [OUT_DIR]       (default runs/headline_finetune; needs
#                                                      `studio` on PATH: . .venv/bin/activate)
#
# Per round, in OUT_DIR/dataN: 12 demonstrations (9 to train on, 3 for validation), 180 scenes
# anywhere in the placement range and 90 + 90 with the mannequin >= 1.5 cm toward the bed's head
# end / foot end; about 45 minutes a round on 2 cores. START (default the shipped 13xs) picks the
# checkpoint round 1 drives and fine-tunes; ROUNDS=1 stops after round 1. Every finished step leaves
# a marker in OUT_DIR/.steps, so running it again after an interruption goes on from the step that
# was cut off (a cut-off collection keeps what it recorded and records its scenes again: start it
# over in a fresh OUT_DIR for the recipe's data; a cut-off training resumes).
set -euo pipefail
OUT=${1:-runs/headline_finetune}
START=${START:-policy/pretrained/sknet_13xs.pt}
ROUNDS=${ROUNDS:-2}
case $ROUNDS in 1 | 2) ;; *) echo "ROUNDS must be 1 or 2, got $ROUNDS" >&2; exit 2 ;; esac
mkdir -p "$OUT/.steps"
PALM2=6,1.5,3,5,1,1.5,1,6,1.5,3,5,1,1.5,1     # the joint-loss weights 13xs was trained with
LEAD=(--torque-feedforward right --beta 0)

STEP_TAG=finetune
. "$(dirname "${BASH_SOURCE[0]}")/steps.sh"   # log, step, resumed, label_validation
# finetune NAME FROM: 6 epochs of FROM on DATA, held near its weights, its checkpoints naming the
# lead its rollouts were driven with (a cut-off one resumes)
finetune() {
    resumed "$1" 6 && return
    studio train --init "$2" --data "$DATA" --out "$OUT/$1" --epochs 6 --lr 0.0005 --threads 2 \
        --angle-channel-weights "$PALM2" --anchor-weight 0.05 --torque-feedforward right
}

# round N FROM: the demonstrations and FROM's relabelled rollouts in OUT/dataN, then OUT/ftN
round() {
    local n=$1 from=$2
    DATA=$OUT/data$n
    step "demos$n" studio demo --episodes 9 --data "$DATA"
    step "validation_demos$n" studio demo --episodes 3 --seed 100 --data "$DATA"
    step "validation_labels$n" label_validation
    step "anywhere$n" studio dagger --checkpoint "$from" --data "$DATA" --bed-heights 59,65,71 --rollouts 60 \
        --seed 30 "${LEAD[@]}"
    step "head_end$n" studio dagger --checkpoint "$from" --data "$DATA" --bed-heights 59,65,71 --rollouts 30 \
        --seed 31 --min-along-cm 1.5 --along-side head "${LEAD[@]}"
    step "foot_end$n" studio dagger --checkpoint "$from" --data "$DATA" --bed-heights 59,65,71 --rollouts 30 \
        --seed 32 --min-along-cm 1.5 --along-side feet "${LEAD[@]}"
    step "ft$n" finetune "ft$n" "$from"
}

round 1 "$START"
[ "$ROUNDS" = 1 ] || round 2 "$OUT/ft1/last.pt"
last=$([ "$ROUNDS" = 1 ] && echo ft1 || echo ft2)
log "done: studio eval --checkpoint $OUT/$last/last.pt --trials 30 --json  (it names the torque lead)"
