# Sourced by scripts/headline_dagger.sh and scripts/headline_finetune.sh: their log lines and
# run-once steps. Needs OUT (the run folder: markers go to OUT/.steps) and DATA (its episode
# library); STEP_TAG names the lines.

# log MSG..: one timestamped line on stderr
log() { printf '[%s %s] %s\n' "${STEP_TAG:-steps}" "$(date +%H:%M:%S)" "$*" >&2; }

# step NAME CMD...: run CMD once; skipped when NAME finished before
step() {
    local name=$1; shift
    if [ -e "$OUT/.steps/$name" ]; then log "$name: done before, skipped"; return; fi
    log "$name: $*"
    "$@"
    touch "$OUT/.steps/$name"
}

# resumed NAME EPOCHS: go on with the training cut off in OUT/NAME; where there is none, or it
# cannot resume (its episodes changed since), clear OUT/NAME for a fresh one and return false
resumed() {
    if [ -e "$OUT/$1/last.pt" ]; then
        log "$1: resuming from $OUT/$1/last.pt"
        studio train --resume --out "$OUT/$1" --epochs "$2" && return 0
        log "$1: cannot resume; starting it over"
    fi
    rm -rf "${OUT:?}/$1"
    return 1
}

# label_validation: the library's episodes after the first nine (the validation demonstrations) to
# the validation split
label_validation() {
    local ids
    ids=$(studio episodes list --data "$DATA" --json | python -c \
        "import json,sys; print(' '.join(e['id'] for e in json.load(sys.stdin)['episodes'][9:]))")
    for id in $ids; do studio episodes label "$id" --split validation --data "$DATA"; done
}
