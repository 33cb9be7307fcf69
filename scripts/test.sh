#!/usr/bin/env bash
# Sets up libtorch if needed (scripts/setup.sh --no-build), then runs the whole test suite
# (what CI runs: .ci/run calls this script with CI=true, where a test whose ../shared/data or
# Python reference is missing fails instead of skipping).
#
#   scripts/test.sh [--fast] [CARGO TEST ARGS...] [-- TEST BINARY ARGS...]
#
# --fast skips the slow tests (named `slow_*`: paper presets, Python reference runs,
# multi-epoch training, CLI train/infer chains, exhaustive corrupt-file sweeps), leaving a
# suite that runs in under a minute after the build (`cargo test --workspace -- --skip slow_`).
# A plain `cargo test` runs everything, like this script without --fast.
# Extra arguments go to `cargo test`.
#
# Then the Python package: it is built with the dev profile (which has the test profile's
# settings, so the dependencies `cargo test` built are reused), installed into the Python
# that has torch (pinned maturin, numpy, pytest, Pillow beside it), and its pytest suite
# (python/tests) runs against the `cfpose` binary `cargo test` built. --fast skips its
# `slow` tests too. CFPOSE_SKIP_PYTHON=1 skips this part.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fast=0
args=()
for a in "$@"; do
    if [[ "$a" == "--fast" ]]; then
        fast=1
    else
        args+=("$a")
    fi
done
if ((fast)); then
    # `--skip` is a test-binary argument: after the caller's `--`, or after one we add.
    has_sep=0
    for a in "${args[@]+"${args[@]}"}"; do
        [[ "$a" == "--" ]] && has_sep=1
    done
    ((has_sep)) || args+=("--")
    args+=("--skip" "slow_")
fi
"$ROOT/scripts/setup.sh" --no-build
# shellcheck disable=SC1091
source "$ROOT/target/cfpose-env.sh"
cd "$ROOT"
echo "[test] cargo test --workspace ${args[*]+"${args[*]}"}"
cargo test --workspace "${args[@]+"${args[@]}"}"
if [[ "${CFPOSE_SKIP_PYTHON:-0}" == 1 ]]; then
    echo "[test] CFPOSE_SKIP_PYTHON=1: the Python package is not tested"
    exit 0
fi
PY="${CFPOSE_PYTHON:-}"
if [[ -z "$PY" ]]; then
    echo "[test] no Python with torch (LIBTORCH is a bare libtorch): the Python package is not tested" >&2
    [[ "${CI:-}" == "true" ]] && exit 1
    exit 0
fi
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
# shellcheck disable=SC2086
"$PY" -m pip install --disable-pip-version-check -q $CFPOSE_PYTHON_REQUIREMENTS
echo "[test] building and installing the Python package (dev profile) into $PY"
started=$SECONDS
MATURIN_PEP517_ARGS="--profile dev" "$PY" -m pip install --disable-pip-version-check -q \
    --no-build-isolation --no-deps --force-reinstall "$ROOT/python"
echo "[test] Python package installed in $((SECONDS - started)) s"
pytest_args=()
((fast)) && pytest_args+=(-m "not slow")
echo "[test] pytest python/tests ${pytest_args[*]+"${pytest_args[*]}"}"
# From the tests folder: `import cfpose` must find the installed package, not python/cfpose.
cd "$ROOT/python/tests"
CFPOSE_BIN="$TARGET/debug/cfpose" "$PY" -m pytest -p no:cacheprovider "${pytest_args[@]+"${pytest_args[@]}"}" .
