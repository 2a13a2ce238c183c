#!/usr/bin/env bash
# Test-time adaptation settings compared on tuning goals outside the reported set (200 test goals
# from index 2000; the reported goals are the first 1000, the training's held-out ones the last
# 512), predicted and executed distance side by side (docs/tta.md):
#   scripts/tta_study.sh RUN [DATA] [OUT]      (defaults: data/whip-paper, runs/tta-study)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RUN="${1:?usage: tta_study.sh RUN [DATA] [OUT]}"
DATA="${2:-data/whip-paper}"
OUT="${3:-runs/tta-study}"
STUDY=tta-study
COMMON=(--data "$DATA" --run "$RUN" --n-goals "${N_GOALS:-200}" --goal-offset 2000 --no-figures)
# shellcheck source=scripts/lib/study.sh
source "$ROOT/scripts/lib/study.sh"
study none
study ddp --tta head --priors ddp
study ddp+kbc --tta head --priors ddp,kbc
study ddp+kbc-lr1e-2 --tta head --priors ddp,kbc --tta-lr 1e-2
study ddp+kbc-10steps --tta head --priors ddp,kbc --tta-steps 10
study ddp+kbc-joints --tta head --priors ddp,kbc --tta-rows joints
study ddp+kbc-rope --tta head --priors ddp,kbc --tta-rows rope
study ddp+kbc+dyn --tta head --priors ddp,kbc,dyn
study ddp+kbc-full --tta full --priors ddp,kbc
python -m didp.bench evals "$OUT"/*
