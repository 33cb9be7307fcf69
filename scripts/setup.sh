#!/usr/bin/env bash
# Sets cfpose up on a fresh machine: finds or installs libtorch 2.11.0 (the version tch 0.24
# wants), records the environment the build and the binary need in target/cfpose-env.sh, and
# builds the release binary (skip with --no-build); with --python, also builds and installs the
# Python package (python/, `import cfpose`) into that Python.
#
#   LIBTORCH=/path/to/libtorch scripts/setup.sh   # use an unpacked libtorch
#   scripts/setup.sh                              # else: a Python torch==2.11.0, or install one
#                                                 #       into .venv from PyPI
#   scripts/setup.sh --python                     # and `pip install` the Python package
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
TORCH_VERSION="2.11.0"
VENV="$ROOT/.venv"
ENV_FILE="$ROOT/target/cfpose-env.sh"
BUILD=1
PYTHON_PACKAGE=0
# What building and testing the Python package needs, pinned (pip installs them into the
# Python that has torch; scripts/test.sh installs them too).
PYTHON_REQUIREMENTS=("maturin==1.16.0" "numpy==2.4.6" "pytest==9.2.0" "pillow==13.0.0")
for arg in "$@"; do
  case "$arg" in
    --no-build) BUILD=0 ;;
    --python) PYTHON_PACKAGE=1 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "setup: unknown argument $arg" >&2; exit 2 ;;
  esac
done

say() { echo "[setup] $*"; }

torch_version_of() { "$1" -c 'import torch; print(torch.__version__)' 2>/dev/null || true; }

mkdir -p "$ROOT/target"
{
  echo "# Written by scripts/setup.sh; sourced by ./cfpose, scripts/test.sh and .ci/run."
} > "$ENV_FILE.tmp"

if [[ -n "${LIBTORCH:-}" ]]; then
  if [[ ! -e "$LIBTORCH/lib/libtorch.so" && ! -e "$LIBTORCH/lib/libtorch_cpu.so" ]]; then
    echo "setup: LIBTORCH=$LIBTORCH has no lib/libtorch.so" >&2
    exit 1
  fi
  say "using LIBTORCH=$LIBTORCH"
  TORCH_LIB="$LIBTORCH/lib"
  {
    echo "export LIBTORCH='$LIBTORCH'"
    echo "unset LIBTORCH_USE_PYTORCH"
  } >> "$ENV_FILE.tmp"
else
  PY=""
  for cand in "$VENV/bin/python" "$(command -v python3 || true)"; do
    [[ -n "$cand" && -x "$cand" ]] || continue
    v="$(torch_version_of "$cand")"
    if [[ "$v" == "$TORCH_VERSION"* ]]; then
      PY="$cand"
      say "found torch $v in $cand"
      break
    elif [[ -n "$v" ]]; then
      say "ignoring torch $v in $cand (need $TORCH_VERSION)"
    fi
  done
  if [[ -z "$PY" ]]; then
    say "no torch $TORCH_VERSION found; creating $VENV and installing torch==$TORCH_VERSION from PyPI"
    say "(a few GB with its CUDA libraries; a minute or more when the wheels are cached)"
    python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install --disable-pip-version-check "torch==$TORCH_VERSION"
    PY="$VENV/bin/python"
  fi
  TORCH_LIB="$("$PY" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')"
  echo "export LIBTORCH_USE_PYTORCH=1" >> "$ENV_FILE.tmp"
  echo "unset LIBTORCH" >> "$ENV_FILE.tmp"
  if [[ "$PY" == "$VENV/bin/python" ]]; then
    # torch-sys runs `python` when VIRTUAL_ENV is set, else `python3`.
    echo "export VIRTUAL_ENV='$VENV'" >> "$ENV_FILE.tmp"
    echo "export PATH='$VENV/bin':\"\$PATH\"" >> "$ENV_FILE.tmp"
  else
    echo "unset VIRTUAL_ENV" >> "$ENV_FILE.tmp"
    echo "export PATH='$(dirname "$PY")':\"\$PATH\"" >> "$ENV_FILE.tmp"
  fi
fi
echo "export CFPOSE_TORCH_LIB='$TORCH_LIB'" >> "$ENV_FILE.tmp"
# The Python with torch (the one the package installs into); empty with a bare LIBTORCH.
echo "export CFPOSE_PYTHON='${PY:-}'" >> "$ENV_FILE.tmp"
echo "export CFPOSE_PYTHON_REQUIREMENTS='${PYTHON_REQUIREMENTS[*]}'" >> "$ENV_FILE.tmp"
echo "export LD_LIBRARY_PATH='$TORCH_LIB'\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}" >> "$ENV_FILE.tmp"
mv "$ENV_FILE.tmp" "$ENV_FILE"
say "libtorch: $TORCH_LIB"
say "environment written to $ENV_FILE"

if [[ "$BUILD" == 1 ]]; then
  # shellcheck disable=SC1090
  source "$ENV_FILE"
  FEATURES=()
  if [[ -e "$TORCH_LIB/libtorch_cuda.so" ]] && command -v nvidia-smi >/dev/null 2>&1; then
    say "CUDA libtorch and a GPU driver present: building with --features cuda"
    FEATURES=(--features cuda)
  fi
  say "building the release binary (cargo build --release -p cfpose); a few minutes the first time"
  cargo build --release -p cfpose "${FEATURES[@]}"
  say "done: run ./cfpose --help"
fi

if [[ "$PYTHON_PACKAGE" == 1 ]]; then
  # shellcheck disable=SC1090
  source "$ENV_FILE"
  if [[ -z "${CFPOSE_PYTHON:-}" ]]; then
    echo "setup: --python needs torch==$TORCH_VERSION in a Python (not a bare LIBTORCH)" >&2
    exit 1
  fi
  say "installing ${PYTHON_REQUIREMENTS[*]} into $CFPOSE_PYTHON"
  "$CFPOSE_PYTHON" -m pip install --disable-pip-version-check -q "${PYTHON_REQUIREMENTS[@]}"
  say "building and installing the Python package (pip install --no-build-isolation ./python)"
  "$CFPOSE_PYTHON" -m pip install --disable-pip-version-check --no-build-isolation --no-deps \
    --force-reinstall "$ROOT/python"
  say "done: $CFPOSE_PYTHON -c 'import cfpose'"
fi
