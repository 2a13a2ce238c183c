#!/usr/bin/env bash
# A timing bound for the f64 evaluation of M and F (README, "Benchmarks"): how fast would it be if
# the per-step Magnus quantities of the rope (strains, Ω, exp, T(Ω), Ṫ, the subspace vectors)
# cost nothing?
#
# It checks out, in a scratch worktree, the commit that last changed
# docs/experiments/free-magnus-bound.patch (HEAD if it is not committed yet) and builds
# `profile_assemble` there twice: as it is, and with the patch applied. The patch computes those
# quantities once per thread and reuses them in every walk (wrong results on purpose; only the
# time means anything). Then it alternates the two binaries and prints µs per evaluation. Both
# come from the kernels the patch was written against, so later changes to them do not break it.
#
#   scripts/free_magnus_bound.sh [evaluations per run, default 200000] [rounds, default 3]
set -euo pipefail

root="$(cd "$(dirname "$0")/.." && pwd)"
evaluations="${1:-200000}"
rounds="${2:-3}"
scratch="$(mktemp -d)"
trap 'git -C "$root" worktree remove --force "$scratch/tree" >/dev/null 2>&1 || true; rm -rf "$scratch"' EXIT

patch="docs/experiments/free-magnus-bound.patch"
base="$(git -C "$root" log -1 --format=%H -- "$patch")"
base="${base:-HEAD}"
git -C "$root" worktree add --quiet --detach "$scratch/tree" "$base"
cp "$root/$patch" "$scratch/free.patch"
build() {
    CARGO_TARGET_DIR="$scratch/target" cargo build --quiet --release -p gvs-core --example profile_assemble --manifest-path "$scratch/tree/Cargo.toml"
    cp "$scratch/target/release/examples/profile_assemble" "$scratch/$1"
}
echo "[bound] building profile_assemble at $(git -C "$scratch/tree" rev-parse --short HEAD), as it is"
build real
echo "[bound] building it with the Magnus quantities computed once"
git -C "$scratch/tree" apply "$scratch/free.patch"
build free

per_evaluation() {
    local start end
    start=$(date +%s.%N)
    "$1" "$evaluations" >/dev/null
    end=$(date +%s.%N)
    python3 -c "print(f'{($end - $start) / $evaluations * 1e6:.2f}')"
}

for round in $(seq "$rounds"); do
    echo "round $round: real $(per_evaluation "$scratch/real") µs, Magnus quantities free $(per_evaluation "$scratch/free") µs per evaluation"
done
