#!/usr/bin/env bash
# Throws on hidden ropes (docs/ropes.md): the nominal plan once, then every method on hidden
# ropes drawn from the rope family, and identification with 2 mm of observation noise on a rope
# outside the family, on the first N_GOALS (default 1000; 300 for the two variants) test goals:
#   scripts/throws_study.sh [DATA] [OUT]        (defaults: data/whip-paper, runs/throws)
# THREADS (default 2) sets the threads; a finished evaluation is not run again; every method
# starts from the one nominal plan (--nominal-plan). Ends with
# `python -m didp.bench throws`, the table and figure of docs/ropes.md.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-paper}"
OUT="${2:-runs/throws}"
N="${N_GOALS:-1000}"
N_VARIANT="${N_VARIANT_GOALS:-300}"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"
run() {  # NAME N ARGS...
    local name="$1" n="$2"; shift 2
    [ -f "$OUT/$name/metrics.json" ] && return
    echo "[throws-study] $name: $*"
    python -m didp.eval --data "$DATA" --n-goals "$n" --threads "${THREADS:-2}" --no-figures \
        --out "$OUT/$name" "$@" > /dev/null
}
run nominal "$N" --policy nearest+refine
for method in identify secant ilc; do
    run "$method-random" "$N" --policy "$method" --true-rope random --nominal-plan "$OUT/nominal"
done
# A rope outside the family: 10 % thicker, damping x0.4, 28 integration points (whip20: 24).
mkdir -p "$OUT"
python -c "from didp import sim; print(sim.WhipModel(rope={'radius': 0.011, 'damping': 400.0, 'points': 28}).to_json())" \
    > "$OUT/other-rope.json"
run identify-random-noise2mm "$N_VARIANT" --policy identify --true-rope random --obs-noise 0.002 \
    --nominal-plan "$OUT/nominal"
run identify-other-noise2mm "$N_VARIANT" --policy identify --true-rope "$OUT/other-rope.json" \
    --obs-noise 0.002 --nominal-plan "$OUT/nominal"
python -m didp.bench throws "$OUT"/identify-random "$OUT"/secant-random "$OUT"/ilc-random \
    "$OUT"/identify-random-noise2mm "$OUT"/identify-other-noise2mm --figure docs/figures/throws.png
