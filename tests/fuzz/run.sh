#!/usr/bin/env bash
# Replays every kept finding, then fuzzes each target for a bounded time.
# Usage: bash tests/fuzz/run.sh SECONDS TARGET... (built by `make fuzz-build`)
# A crash, sanitizer report, timeout or memory blow-up fails the run; the
# input that caused it is left in build-fuzz/findings/ to be fixed and then
# kept in tests/data/fuzz/regressions/TARGET/.
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds=$1
shift
status=0
for t in "$@"; do
    bin=bin-fuzz/fuzz_$t
    regressions=tests/data/fuzz/regressions/$t
    if compgen -G "$regressions/*" >/dev/null; then
        echo "fuzz $t: replaying $(ls "$regressions" | wc -l) kept findings"
        "$bin" -rss_limit_mb=2048 -timeout=10 "$regressions"/* >"build-fuzz/replay-$t.log" 2>&1 ||
            { echo "fuzz $t: a kept finding fails again (build-fuzz/replay-$t.log)"; status=1; }
    fi
    work=build-fuzz/corpus/$t
    mkdir -p "$work" build-fuzz/findings
    echo "fuzz $t: ${seconds} s"
    if ! "$bin" -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
        -artifact_prefix="build-fuzz/findings/$t-" "$work" "tests/data/fuzz/corpus/$t" >"build-fuzz/fuzz-$t.log" 2>&1; then
        echo "fuzz $t: FINDING (see build-fuzz/fuzz-$t.log and build-fuzz/findings/)"
        tail -30 "build-fuzz/fuzz-$t.log"
        status=1
    else
        grep -E "stat::number_of_executed_units|cov:" "build-fuzz/fuzz-$t.log" | tail -2 | sed "s/^/fuzz $t: /"
    fi
done
exit $status
