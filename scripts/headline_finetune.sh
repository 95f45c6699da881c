#!/usr/bin/env bash
# The shipped policy from iteration 13xs (policy/pretrained/sknet_13xs.pt, the last training of
# scripts/headline_dagger.sh's fourth draw): fresh scenes at the training heights driven by 13xs
# with the right arm's torque lead, relabelled by the scripted demonstrator, whose descent now
# passes the upper back with more room (studio/teleop/scripted.py, VIA_X_OFFSET_M and
# HOVER_X_OFFSET_M), then 6 epochs of 13xs on them, held near its weights (--anchor-weight 0.05).
#
#   bash scripts/headline_finetune.sh [OUT_DIR]       (default runs/headline_finetune; needs
#                                                      `studio` on PATH: . .venv/bin/activate)
#
# 12 demonstrations (9 to train on, 3 for validation), 180 scenes anywhere in the placement range
# and 90 + 90 with the mannequin >= 1.5 cm toward the bed's head end / foot end; about 45 minutes
# on 2 cores. START (default the shipped 13xs) picks the checkpoint to drive and fine-tune. Every
# finished step leaves a marker in OUT_DIR/.steps, so running it again after an interruption goes
# on from the step that was cut off (a cut-off collection keeps what it recorded and records its
# scenes again: start it over in a fresh OUT_DIR for the recipe's data; a cut-off training resumes).
set -euo pipefail
OUT=${1:-runs/headline_finetune}
START=${START:-policy/pretrained/sknet_13xs.pt}
DATA=$OUT/data
mkdir -p "$OUT/.steps"
PALM2=6,1.5,3,5,1,1.5,1,6,1.5,3,5,1,1.5,1     # the joint-loss weights 13xs was trained with
LEAD=(--torque-feedforward right --beta 0)

STEP_TAG=finetune
. "$(dirname "${BASH_SOURCE[0]}")/steps.sh"   # log, step, resumed, label_validation
# finetune: 6 epochs of START on everything recorded, held near its weights (a cut-off one resumes)
finetune() {
    resumed ft 6 && return
    studio train --init "$START" --data "$DATA" --out "$OUT/ft" --epochs 6 --lr 0.0005 --threads 2 \
        --angle-channel-weights "$PALM2" --anchor-weight 0.05
}

step demos studio demo --episodes 9 --data "$DATA"
step validation_demos studio demo --episodes 3 --seed 100 --data "$DATA"
step validation_labels label_validation
step anywhere studio dagger --checkpoint "$START" --data "$DATA" --bed-heights 59,65,71 --rollouts 60 --seed 30 "${LEAD[@]}"
step head_end studio dagger --checkpoint "$START" --data "$DATA" --bed-heights 59,65,71 --rollouts 30 --seed 31 \
    --min-along-cm 1.5 --along-side head "${LEAD[@]}"
step foot_end studio dagger --checkpoint "$START" --data "$DATA" --bed-heights 59,65,71 --rollouts 30 --seed 32 \
    --min-along-cm 1.5 --along-side feet "${LEAD[@]}"
step ft finetune
log "done: studio eval --checkpoint $OUT/ft/last.pt --torque-feedforward right --trials 30 --json"
