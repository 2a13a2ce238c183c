#!/usr/bin/env bash
# Re-runs every evaluation the README reports, from the committed checkpoints, on the first
# N_GOALS (default 1000) test goals of the paper dataset:
#   scripts/reproduce_results.sh [DATA] [OUT]        (defaults: data/whip-paper, runs/paper-tables)
# That is `python -m didp.bench paper-tables`: the paper's four tables and the baselines, each
# row an ordinary `python -m didp.eval` run in OUT/ROW (its report.md has the exact command),
# reused when it already finished with the same settings; then the README's two rows beyond the
# tables (the θ-space policy, and DIDP + refine at its default: 8 samples, the best 4 refined,
# three rounds of proposals), each skipped
# when OUT/NAME/metrics.json exists. The dataset comes from
# `python -m didp.datagen --out data/whip-paper --preset paper`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-paper}"
OUT="${2:-runs/paper-tables}"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"
python -m didp.bench paper-tables --data "$DATA" --runs "$ROOT/checkpoints" \
    --n-goals "${N_GOALS:-1000}" --threads "${THREADS:-2}" --out "$OUT"
N="${N_GOALS:-1000}"
extra() {  # NAME, then didp.eval options
    local name="$1"; shift
    [ -f "$OUT/$name/metrics.json" ] || python -m didp.eval --data "$DATA" --n-goals "$N" \
        --threads "${THREADS:-2}" --out "$OUT/$name" "$@"
}
extra theta-il --run "$ROOT/checkpoints/didp-cpu-theta-il"
extra full-refine-rounds3 --policy didp+refine --run "$ROOT/checkpoints/didp-cpu-full-il"
