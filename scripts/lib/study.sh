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
