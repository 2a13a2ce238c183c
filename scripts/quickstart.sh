#!/usr/bin/env bash
# Sets everything up (scripts/setup.sh) and runs the main job on a small default: simulates a
# batch of random θ (SPEC §3.1), prints the tip positions at T and writes a picture of a few rope
# trajectories to out/quickstart/. Extra arguments go to `python -m didp.quickstart`
# (e.g. --n 16 --seed 1 --out out/demo).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

"$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"
python -m didp.quickstart "$@"
