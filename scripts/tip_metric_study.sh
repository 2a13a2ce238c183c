#!/usr/bin/env bash
# The tip-metric imitation loss against today's (docs/training.md): in each learning space SPACE
# (default "theta full") two runs of the `cpu` preset side by side, one thread each, so they
# train for equal time: today's ‖Q − Q̂0‖² (--lambda-q 1) and the tip metric ‖J (θ̂ − θ)‖² / σ_goal²
# with a small ridge (--lambda-tip 1 --lambda-q RIDGE, default 0.01; RIDGE may list several, each
# trained beside the others: OUT/SPACE-tip for 0.01, OUT/SPACE-tip-rRIDGE otherwise; on 2 cores
# each run then gets less than a core, equally; SIGNAL=1 weighs the tip term by each sample's
# signal fraction ᾱ_t, --tip-signal-weighted 1, in runs named …-sw). Each run is then evaluated
# on the first N_GOALS test goals (default 1000), executed without refinement; ends with the
# tables of `python -m didp.bench runs` and `evals`.
#   scripts/tip_metric_study.sh [DATA] [OUT]        (defaults: data/whip-paper, runs/tip-metric)
# DATA needs its Jacobian layer (`python -m didp.datagen --out DATA --jacobians`). STEPS
# overrides the preset's steps (shorter comparisons); a finished run or evaluation is not run
# again, an interrupted run resumes. TRAIN_THREADS: torch threads per run (default 1).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-paper}"
OUT="${2:-runs/tip-metric}"
N="${N_GOALS:-1000}"
RIDGES=(${RIDGE:-0.01})
STUDY=tip-metric
COMMON=(--data "$DATA" --n-goals "$N" --threads 2 --no-figures)
# shellcheck source=scripts/lib/study.sh
source "$ROOT/scripts/lib/study.sh"
steps=()
[ -n "${STEPS:-}" ] && steps=(--steps "$STEPS")
TRAIN_RUNTIME=(--threads "${TRAIN_THREADS:-1}" --no-progress)
signal=()
[ "${SIGNAL:-0}" = 1 ] && signal=(--tip-signal-weighted 1)
# tip_name RIDGE: the name of the tip-metric run with that ridge.
tip_name() {
    local name=tip
    [ "$1" = 0.01 ] || name="tip-r$1"
    if [ "${SIGNAL:-0}" = 1 ]; then echo "$name-sw"; else echo "$name"; fi
}
runs=()
for space in ${SPACE:-theta full}; do
    losses=(q)
    train "$OUT/$space-q" --data "$DATA" --space "$space" "${steps[@]}" &
    for ridge in "${RIDGES[@]}"; do
        name="$(tip_name "$ridge")"
        losses+=("$name")
        train "$OUT/$space-$name" --data "$DATA" --space "$space" --lambda-tip 1 \
            --lambda-q "$ridge" ${signal[@]+"${signal[@]}"} "${steps[@]}" &
    done
    wait
    for loss in "${losses[@]}"; do
        runs+=("$OUT/$space-$loss")
        study "eval-$space-$loss" --run "$OUT/$space-$loss"
    done
done
python -m didp.bench runs "${runs[@]}"
python -m didp.bench evals "$OUT"/eval-*
