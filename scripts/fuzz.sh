#!/usr/bin/env bash
# Fuzzes the cfpose-data parsers (fuzz/fuzz_targets/{ply,results_csv}.rs) with cargo-fuzz.
#
# Usage: scripts/fuzz.sh [TARGET...]     (default: ply results_csv)
#   FUZZ_SECONDS  seconds per target (default 60)
#
# Seeds come from fuzz/corpus/<target>/ and the committed regression inputs; new corpus
# entries go to a scratch folder, so the seed folders stay small. Any crash, timeout, OOM or
# leak input is copied into crates/cfpose-data/tests/fuzz_regressions/<target>/, where
# `cargo test -p cfpose-data --test fuzz_regressions` replays it. Exits non-zero when a target
# found something. Needs the nightly toolchain (`cargo +nightly`).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
seconds="${FUZZ_SECONDS:-60}"
# Per-input limit: anything slower than this on the small inputs is a hang worth keeping.
per_input_timeout_s=10
targets=("$@")
if [ "${#targets[@]}" -eq 0 ]; then
    targets=(ply results_csv)
fi

if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    echo "fuzz.sh: installing cargo-fuzz" >&2
    cargo install cargo-fuzz --locked
fi

scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
regressions="$root/crates/cfpose-data/tests/fuzz_regressions"
status=0

cd "$root/fuzz"
for target in "${targets[@]}"; do
    corpus="$scratch/corpus/$target"
    artifacts="$scratch/artifacts/$target"
    mkdir -p "$corpus" "$artifacts" "$regressions/$target"
    seeds=("$root/fuzz/corpus/$target")
    seeds+=("$regressions/$target")
    log="$scratch/$target.log"
    echo "fuzz.sh: $target for ${seconds}s" >&2
    set +e
    cargo +nightly fuzz run "$target" "$corpus" "${seeds[@]}" -- \
        -max_total_time="$seconds" -timeout="$per_input_timeout_s" \
        -artifact_prefix="$artifacts/" -print_final_stats=1 2>&1 | tee "$log" >&2
    rc=${PIPESTATUS[0]}
    set -e
    found=0
    for f in "$artifacts"/crash-* "$artifacts"/timeout-* "$artifacts"/oom-* "$artifacts"/leak-* \
        "$artifacts"/slow-unit-*; do
        [ -e "$f" ] || continue
        cp "$f" "$regressions/$target/"
        echo "fuzz.sh: $target: kept $(basename "$f") in $regressions/$target/" >&2
        found=1
    done
    runs="$(grep -Eo 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -Eo '[0-9]+$' \
        | awk '{s += $1} END {print s + 0}')"
    echo "fuzz.sh: $target: $runs executions in ${seconds}s, exit $rc" >&2
    echo "$target executions=$runs exit=$rc"
    if [ "$rc" -ne 0 ] || [ "$found" -ne 0 ]; then
        status=1
    fi
done
exit "$status"
