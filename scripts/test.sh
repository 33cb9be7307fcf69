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
