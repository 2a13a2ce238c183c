#!/usr/bin/env bash
# The first-order track (docs/benchmark.md): policies that use the dataset's exact Jacobians.
# On the tuning goals (N_TUNE test goals from TUNE_OFFSET; defaults 300 and 2000) the first-order lookup's choices
# (neighbours K = 4, 8, 16; the smallest-step and the consensus rules; the Cartesian chart); on
# the first N_GOALS test goals (default 1000) nearest, first-order (the curvature rule, and the
# smallest step), and nearest + refine started from the stored Jacobians and from simulated
# ones, one after the other (their seconds per goal compare);
# ends with the table of `python -m didp.bench evals`.
#   scripts/first_order_study.sh [DATA] [OUT]        (defaults: data/whip-paper, runs/first-order)
# DATA needs its Jacobian layer: `python -m didp.datagen --out DATA --jacobians`. A finished
# evaluation is not run again. THREADS (default 2) sets the evaluations' threads.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-paper}"
OUT="${2:-runs/first-order}"
N="${N_GOALS:-1000}"
N_TUNE="${N_TUNE:-300}"
TUNE_OFFSET="${TUNE_OFFSET:-2000}"
STUDY=first-order
COMMON=(--data "$DATA" --threads "${THREADS:-2}" --no-figures)
# shellcheck source=scripts/lib/study.sh
source "$ROOT/scripts/lib/study.sh"
run() {  # NAME N OFFSET ARGS...: an evaluation on N test goals from OFFSET
    local name="$1" n="$2" offset="$3"; shift 3
    study "$name" --n-goals "$n" --goal-offset "$offset" "$@"
}
for k in 4 8 16; do
    run "tune/k$k" "$N_TUNE" "$TUNE_OFFSET" --policy first-order --neighbours "$k"
done
run tune/step "$N_TUNE" "$TUNE_OFFSET" --policy first-order --first-order-rule step
run tune/consensus "$N_TUNE" "$TUNE_OFFSET" --policy first-order --first-order-rule consensus
run tune/cartesian "$N_TUNE" "$TUNE_OFFSET" --policy first-order --first-order-chart cartesian
run nearest "$N" 0 --policy nearest
run first-order "$N" 0 --policy first-order
run first-order-step "$N" 0 --policy first-order --first-order-rule step
run nearest-refine-stored "$N" 0 --policy nearest+refine
run nearest-refine-simulated "$N" 0 --policy nearest+refine --stored-jacobians off
python -m didp.bench evals "$OUT"/tune/* "$OUT"/nearest "$OUT"/first-order "$OUT"/first-order-step \
    "$OUT"/nearest-refine-stored "$OUT"/nearest-refine-simulated
