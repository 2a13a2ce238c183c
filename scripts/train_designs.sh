#!/usr/bin/env bash
# Trains a few denoiser designs for the same number of steps on one dataset, one after the other,
# and prints their held-out loss and predicted / executed distances (docs/training.md):
#   scripts/train_designs.sh DATA OUT [STEPS] [DESIGN ...]
# THREADS=k in the environment sets --threads. DESIGN names are the keys of the `designs` table below (default: all of them). Each run is an
# ordinary `python -m didp.train` run in OUT/NAME; an existing finished run is not retrained.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${1:?usage: train_designs.sh DATA OUT [STEPS] [DESIGN ...]}"
OUT="${2:?usage: train_designs.sh DATA OUT [STEPS] [DESIGN ...]}"
STEPS="${3:-1500}"
shift $(( $# < 3 ? $# : 3 ))
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"

declare -A designs=(
    [base]=""
    [fourier6]="--goal-fourier 6"
    [cfg]="--goal-fourier 6 --p-uncond 0.1"
    [joint5]="--goal-fourier 6 --joint-weight 5"
    [no-qd]="--goal-fourier 6 --lambda-qd 0"
    [memory-only]="--cond-in-frames 0"
    [small]="--n-layer 3 --n-emb 96"
)
names=("$@")
if [ "${#names[@]}" -eq 0 ]; then names=("${!designs[@]}"); fi
common=(--data "$DATA" --preset cpu --steps "$STEPS" --warmup-steps 200 --eval-every 500
        --val-goals 256 --no-progress)
# THREADS=1 runs each design on one thread (two scripts side by side use a 2-core machine best).
if [ -n "${THREADS:-}" ]; then common+=(--threads "$THREADS"); export OMP_NUM_THREADS="$THREADS"; fi
for name in "${names[@]}"; do
    if [ -z "${designs[$name]+x}" ]; then echo "unknown design $name (known: ${!designs[*]})" >&2; exit 2; fi
    run="$OUT/$name"
    if [ -f "$run/status.json" ] && grep -q '"finished"' "$run/status.json"; then
        echo "[designs] $name: already finished"; continue
    fi
    rm -rf "$run"
    echo "[designs] $name: python -m didp.train ${common[*]} ${designs[$name]} --out $run"
    # shellcheck disable=SC2086
    python -m didp.train "${common[@]}" ${designs[$name]} --out "$run"
done
python -m didp.bench runs "$OUT"/*
