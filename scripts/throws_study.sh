#!/usr/bin/env bash
# Throws on hidden ropes (docs/ropes.md): the nominal plan once, every method on hidden ropes
# drawn from the rope family, and
# identification with 2 mm of observation noise on a rope outside the family and on family
# ropes, on the first N_GOALS (default 1000) test goals (N_OTHER_GOALS for the rope outside the
# family, N_NOISE_GOALS for the noisy family ropes, N_BASELINE_GOALS for secant and ilc; each
# defaults to N_GOALS):
#   scripts/throws_study.sh [DATA] [OUT]        (defaults: data/whip-ropes, runs/throws)
# DATA is made by `python -m didp.datagen --out data/whip-ropes --preset ropes` (the planner's
# library: identify's starts are looked up by goal and fitted rope); a one-rope dataset
# (data/whip-paper) works too, with the nominal plan's proposals as the starts. The policies told
# the rope are scripts/ropes_told.sh.
# THREADS (default 2) sets the threads; a finished evaluation is not run again; every method
# starts from the one nominal plan (--nominal-plan). Ends with
# `python -m didp.bench throws`, the table and figure of docs/ropes.md.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-ropes}"
OUT="${2:-runs/throws}"
N="${N_GOALS:-1000}"
N_OTHER="${N_OTHER_GOALS:-$N}"
N_NOISE="${N_NOISE_GOALS:-$N}"
N_BASELINE="${N_BASELINE_GOALS:-$N}"
STUDY=throws-study
COMMON=(--data "$DATA" --threads "${THREADS:-2}" --no-figures)
# shellcheck source=scripts/lib/study.sh
source "$ROOT/scripts/lib/study.sh"
run() {  # NAME N ARGS...: an evaluation on the first N test goals
    local name="$1" n="$2"; shift 2
    study "$name" --n-goals "$n" "$@"
}
run nominal "$N" --policy nearest+refine --rope nominal
run identify-random "$N" --policy identify --true-rope random --nominal-plan "$OUT/nominal"
# A rope outside the family: 10 % thicker, damping x0.4, 28 integration points (whip20: 24).
mkdir -p "$OUT"
python -c "from didp import sim; print(sim.WhipModel(rope={'radius': 0.011, 'damping': 400.0, 'points': 28}).to_json())" \
    > "$OUT/other-rope.json"
run identify-other-noise2mm "$N_OTHER" --policy identify --true-rope "$OUT/other-rope.json" \
    --obs-noise 0.002 --nominal-plan "$OUT/nominal"
run identify-random-noise2mm "$N_NOISE" --policy identify --true-rope random --obs-noise 0.002 \
    --nominal-plan "$OUT/nominal"
for method in secant ilc; do
    run "$method-random" "$N_BASELINE" --policy "$method" --true-rope random \
        --nominal-plan "$OUT/nominal"
done
dirs=()
for name in identify-random identify-other-noise2mm identify-random-noise2mm secant-random ilc-random; do
    [ -f "$OUT/$name/metrics.json" ] && dirs+=("$OUT/$name")
done
python -m didp.bench throws "${dirs[@]}" --figure docs/figures/throws.png
