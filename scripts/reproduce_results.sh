#!/usr/bin/env bash
# Re-runs every evaluation the README reports, from the committed checkpoints, on the first
# N_GOALS (default 1000) test goals of the paper dataset:
#   scripts/reproduce_results.sh [DATA] [OUT]        (defaults: data/whip-paper, runs/results)
# Each evaluation is an ordinary `python -m didp.eval` run in OUT/NAME (skipped when its
# metrics.json exists); the paper's tables come last (`python -m didp.bench paper-tables`).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:-data/whip-paper}"
OUT="${2:-runs/results}"
N="${N_GOALS:-1000}"
CK="$ROOT/checkpoints"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"

run() {  # NAME ARGS...: one evaluation into OUT/NAME
    local name="$1"; shift
    if [ -f "$OUT/$name/metrics.json" ]; then echo "[results] $name: done"; return; fi
    echo "[results] $name: python -m didp.eval --data $DATA --n-goals $N $* --out $OUT/$name"
    python -m didp.eval --data "$DATA" --n-goals "$N" "$@" --out "$OUT/$name"
}

run nearest --policy nearest
run nearest+refine --policy nearest+refine --samples 4
for ck in "$CK"/didp-cpu-*; do
    [ -f "$ck/config.json" ] || continue
    name="$(basename "$ck")"
    run "$name" --run "$ck"
    if grep -q '"space": "full"' "$ck/config.json"; then
        run "$name-tta" --run "$ck" --tta head --priors ddp,kbc
    fi
done
if [ -d "$CK/didp-cpu-full-il" ]; then
    run didp+refine --policy didp+refine --run "$CK/didp-cpu-full-il" --samples 4
fi
python -m didp.bench paper-tables --data "$DATA" --runs "$CK" --n-goals "$N" --out "$OUT/paper-tables"
