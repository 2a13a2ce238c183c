#!/usr/bin/env bash
# Told the rope (docs/ropes.md): on the rope-family dataset every policy is told each goal's own
# rope and executed on it. Trains the θ-space DIDP with and without the rope in its condition
# (2,000 steps of 512, one thread each, side by side), then evaluates nearest, nearest + refine,
# both DIDP runs on the first N_GOALS (default 1000) test goals, and the rope-conditioned
# DIDP + refine on the first N_REFINE_GOALS (default N_GOALS); ends with the table of
# `python -m didp.bench evals`.
#   scripts/ropes_told.sh [DATA] [OUT]        (defaults: data/whip-ropes, runs/ropes)
# DATA is made by `python -m didp.datagen --out data/whip-ropes --preset ropes`. A finished
# training run or evaluation is not run again. THREADS (default 2) sets the evaluations' threads.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-ropes}"
OUT="${2:-runs/ropes}"
N="${N_GOALS:-1000}"
N_REFINE="${N_REFINE_GOALS:-$N}"
STUDY=ropes-told
COMMON=(--data "$DATA" --threads "${THREADS:-2}" --no-figures)
# shellcheck source=scripts/lib/study.sh
source "$ROOT/scripts/lib/study.sh"
for c in 1 0; do
    trained "$OUT/theta-rope$c" || python -m didp.train --data "$DATA" --out "$OUT/theta-rope$c" \
        --space theta --rope-condition "$c" --steps 2000 --threads 1 --no-progress &
done
wait
run() {  # NAME N ARGS...: an evaluation on the first N test goals
    local name="$1" n="$2"; shift 2
    study "$name" --n-goals "$n" "$@"
}
run nearest "$N" --policy nearest
run nearest-refine "$N" --policy nearest+refine --rounds 3
run didp-rope1 "$N" --run "$OUT/theta-rope1"
run didp-rope0 "$N" --run "$OUT/theta-rope0"
run didp-rope1-refine "$N_REFINE" --policy didp+refine --run "$OUT/theta-rope1"
python -m didp.bench evals "$OUT"/nearest "$OUT"/nearest-refine "$OUT"/didp-rope1 \
    "$OUT"/didp-rope0 "$OUT"/didp-rope1-refine
