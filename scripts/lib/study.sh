# Shared by the study scripts (scripts/*_study.sh, scripts/ropes_told.sh), which source it after
# setting ROOT (the repository), STUDY (their log tag), OUT (their output folder) and COMMON (an
# array: the arguments every evaluation of the study takes). Activates the project's virtual
# environment (DIDP_VENV, default ROOT/.venv).
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"

# study NAME ARGS...: `python -m didp.eval COMMON ARGS --out OUT/NAME`, unless OUT/NAME already
# holds a finished evaluation (later ARGS override COMMON's).
study() {
    local name="$1"; shift
    [ -f "$OUT/$name/metrics.json" ] && return
    echo "[$STUDY] $name: $*"
    python -m didp.eval "${COMMON[@]}" "$@" --out "$OUT/$name" > /dev/null
}

# trained RUN: true when the training run in RUN has finished.
trained() {
    python -c "import json, sys; sys.exit(json.load(open(sys.argv[1]))['state'] != 'finished')" \
        "$1/status.json" 2>/dev/null
}

# train RUN ARGS...: `python -m didp.train --out RUN ARGS`, or, when RUN holds an interrupted run,
# `python -m didp.train --out RUN --resume` with the run's own settings; nothing when RUN has
# finished. Extra `python -m didp.train` options for both cases (threads, progress) go in
# TRAIN_RUNTIME, an array.
train() {
    local run="$1"; shift
    trained "$run" && return
    if [ -f "$run/status.json" ]; then
        python -m didp.train --out "$run" --resume ${TRAIN_RUNTIME[@]+"${TRAIN_RUNTIME[@]}"}
    else
        python -m didp.train --out "$run" "$@" ${TRAIN_RUNTIME[@]+"${TRAIN_RUNTIME[@]}"}
    fi
}
