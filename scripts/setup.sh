#!/usr/bin/env bash
# Sets up a development environment from scratch, idempotently:
#   1. a virtual environment in .venv (created if missing),
#   2. the Python dependencies (installed only when missing: fast when already there),
#   3. the native extension didp._gvs, built in release mode by `maturin develop`.
# Needs: bash, python3 (>= 3.10) with venv/pip, a Rust toolchain (cargo), network to PyPI and
# crates.io the first time. Safe without a terminal (CI=true, no stdin).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${DIDP_VENV:-$ROOT/.venv}"
PYTHON="${PYTHON:-python3}"

say() { printf '[setup] %s\n' "$*"; }

if ! command -v cargo >/dev/null 2>&1; then
    if [ -x "$HOME/.cargo/bin/cargo" ]; then
        export PATH="$HOME/.cargo/bin:$PATH"
    else
        echo "[setup] error: cargo (the Rust toolchain) is not on PATH; install it from https://rustup.rs" >&2
        exit 1
    fi
fi

if [ ! -x "$VENV/bin/python" ]; then
    say "creating the virtual environment $VENV with $("$PYTHON" --version 2>&1)"
    "$PYTHON" -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
else
    say "using the virtual environment $VENV ($("$VENV/bin/python" --version 2>&1))"
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"

# Python packages: import name -> pip requirement. torch is the large one; it is only needed by
# didp.fk and the learning code, but the test suite uses it.
missing=()
check() { python -c "import $1" >/dev/null 2>&1 || missing+=("$2"); }
check numpy "numpy>=1.24"
check safetensors "safetensors>=0.4"
check polars "polars>=1.0"
check tqdm "tqdm>=4.60"
check matplotlib "matplotlib>=3.7"
check torch "torch>=2.1"
check pytest "pytest>=7"
check mypy "mypy>=1.10"
check maturin "maturin>=1.9,<2"
if [ "${#missing[@]}" -gt 0 ]; then
    say "installing missing Python packages: ${missing[*]}"
    python -m pip install --quiet --disable-pip-version-check "${missing[@]}"
else
    say "Python dependencies already installed"
fi

say "building the native extension didp._gvs (maturin develop --release)"
maturin develop --release
python -c "import didp, didp.sim; print('[setup] didp', didp.__version__, 'ready:', didp.sim.default_model())"
