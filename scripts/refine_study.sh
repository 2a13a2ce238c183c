#!/usr/bin/env bash
# Refinement settings compared on tuning goals outside the reported set (test goals from index
# 2000; the reported goals are the first 1000), executed distance and time per goal
# (docs/refine.md):
#   scripts/refine_study.sh RUN [DATA] [OUT]   (defaults: data/whip-paper, runs/refine-study)
# N_GOALS (default 100) sets the number of goals, THREADS (default 1) the threads; a finished
# setting is not run again. Every study names its proposals and rounds, so the policies' defaults
# (4 nearest θ; 8 DIDP samples, best 4 refined, 3 rounds) do not change what it measures.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RUN="${1:?usage: refine_study.sh RUN [DATA] [OUT]}"
DATA="${2:-data/whip-paper}"
OUT="${3:-runs/refine-study}"
STUDY=refine-study
COMMON=(--data "$DATA" --n-goals "${N_GOALS:-100}" --goal-offset 2000 --no-figures
        --threads "${THREADS:-1}")
# shellcheck source=scripts/lib/study.sh
source "$ROOT/scripts/lib/study.sh"
# The first studies were measured with an exact Jacobian at every trial point, 8 per start.
exact=(--refine-jacobian exact --refine-iters 8)
# DIDP proposals: θ fitted to the joint path, against the path's own spline knots
study didp-theta-s4 --policy didp+refine --run "$RUN" --samples 4 --rounds 1 "${exact[@]}"
study didp-knots-s4 --policy didp+refine --run "$RUN" --samples 4 --refine-space knots "${exact[@]}"
# how many proposals and how many of them refined
study didp-theta-s8-k4 --policy didp+refine --run "$RUN" --samples 8 --starts 4 --rounds 1 "${exact[@]}"
study nearest-s1 --policy nearest+refine --samples 1 "${exact[@]}"
study nearest-s4 --policy nearest+refine --samples 4 "${exact[@]}"
study nearest-s8-k4 --policy nearest+refine --samples 8 --starts 4 "${exact[@]}"
# the iteration budget per start
study nearest-s4-iter16 --policy nearest+refine --samples 4 --refine-jacobian exact --refine-iters 16
# The Jacobian at the trial points: exact, or secant updates between exact ones (the default);
# 300 goals, 2 threads, three rounds of 8 DIDP samples (the later options override COMMON's).
jac=(--policy didp+refine --run "$RUN" --samples 8 --starts 4 --rounds 3 --n-goals 300 --threads 2)
study jac-exact "${jac[@]}" "${exact[@]}"
study jac-broyden-half "${jac[@]}" --refine-iters 8 --refine-rollouts 16 --refine-refresh-above 0.5
study jac-broyden-iter8 "${jac[@]}" --refine-iters 8 --refine-rollouts 16
study jac-broyden "${jac[@]}"
python -m didp.bench evals "$OUT"/*
