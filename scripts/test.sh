#!/usr/bin/env bash
# Sets everything up (scripts/setup.sh) and runs every test: the Rust tests of gvs-core, then the
# Python suite (pytest tests/). Both suites always run; the script exits non-zero if either
# failed, including when pytest collects no tests. Extra arguments go to pytest, e.g.
# `scripts/test.sh -k jacobian`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

"$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"

# gvs-py is a cdylib for the Python extension (it links against the interpreter only when Python
# loads it); it has no Rust tests and is exercised by pytest, so cargo tests the core only, in
# the quick-release profile (Cargo.toml): optimised as release, built in less time.
echo "[test] cargo test --profile quick-release -p gvs-core"
set +e
cargo test --profile quick-release -p gvs-core
cargo_rc=$?

echo "[test] pytest tests/"
python -m pytest tests/ "$@"
pytest_rc=$?
set -e

failed=0
if [ "$cargo_rc" -ne 0 ]; then
    echo "[test] FAILED: cargo test (exit $cargo_rc)" >&2
    failed=1
fi
if [ "$pytest_rc" -eq 5 ]; then
    echo "[test] FAILED: pytest collected no tests" >&2
    failed=1
elif [ "$pytest_rc" -ne 0 ]; then
    echo "[test] FAILED: pytest (exit $pytest_rc)" >&2
    failed=1
fi
if [ "$failed" -ne 0 ]; then
    exit 1
fi
echo "[test] all tests passed (cargo test + pytest)"
