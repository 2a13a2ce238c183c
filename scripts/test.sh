#!/usr/bin/env bash
# Sets everything up (scripts/setup.sh) and runs every test: the Rust tests of gvs-core, then the
# Python suite (pytest tests/). Exits non-zero on any failure, including "no tests collected".
# Extra arguments go to pytest, e.g. `scripts/test.sh -k jacobian`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

"$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "${DIDP_VENV:-$ROOT/.venv}/bin/activate"

# gvs-py is a cdylib for the Python extension (it links against the interpreter only when Python
# loads it); it has no Rust tests and is exercised by pytest, so cargo tests the core only.
echo "[test] cargo test --release -p gvs-core"
cargo test --release -p gvs-core

echo "[test] pytest tests/"
set +e
python -m pytest tests/ "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "[test] error: pytest collected no tests" >&2
    exit 1
fi
if [ "$rc" -ne 0 ]; then
    echo "[test] pytest failed (exit $rc)" >&2
    exit "$rc"
fi
echo "[test] all tests passed"
