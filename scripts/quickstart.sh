#!/usr/bin/env bash
# Sets everything up (scripts/setup.sh) and runs the main job on a small default: the whole
# pipeline (simulate, a small dataset, a short DIDP training run, evaluation executed in the
# simulator with test-time adaptation and refinement, a report with figures) into
# out/quickstart/, about 5 minutes on 2 cores after the install (within 15 minutes with it on a
# machine half as fast). Extra arguments go to `python -m didp.quickstart` (e.g.
# --train-minutes 20 --out out/longer, or --fresh to start over).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

"$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"
python -m didp.quickstart "$@"
