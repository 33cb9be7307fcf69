#!/usr/bin/env bash
# Sets up libtorch if needed (scripts/setup.sh --no-build), then runs the whole test suite.
# Extra arguments go to `cargo test`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup.sh" --no-build
# shellcheck disable=SC1091
source "$ROOT/target/cfpose-env.sh"
cd "$ROOT"
echo "[test] cargo test --workspace $*"
cargo test --workspace "$@"
