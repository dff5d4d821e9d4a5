#!/usr/bin/env bash
# A reference that is not our tracer (issue 13): the parallel-plane scene
# (tests/scenes/parallel.toml, one crossed grid parallel to the light and the
# ground) has an exact V, a convolution of the grid's pattern with the
# light, computed per receiver by tests/analytic/parallel_plane.py. Both
# `sample --mc` (a bias in the tracer would show here and cancel out
# everywhere else) and the filter are measured against it, and the filter's
# error must fall as rays are added.
#
#   PYTHON=build/pyenv/bin/python bash tests/analytic_test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
PY=${PYTHON:-build/pyenv/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
S=tests/scenes/parallel.toml

source tests/lib.sh
rmse() { "$BIN/slf-compare" "$1" "$2" --csv --check | cut -d, -f2; }

"$BIN/sample" $S --mc 1024 --receivers "$tmp/r.exr" -o "$tmp/mc1024.exr" -q
"$BIN/sample" $S --mc 16 --receivers "$tmp/r.exr" -o "$tmp/mc16.exr" -q
"$PY" tests/analytic/parallel_plane.py "$tmp/r.exr" "$tmp/exact.exr"

# Monte Carlo converges to the exact V: at 1024 rays its error is noise
# (measured 0.0021), at 16 rays (measured 0.052) what 16 stratified rays give.
mc1024=$(rmse "$tmp/exact.exr" "$tmp/mc1024.exr")
mc16=$(rmse "$tmp/exact.exr" "$tmp/mc16.exr")
check_below "parallel plane: sample --mc 1024 against the exact convolution" "$mc1024" 0.003
check_below "parallel plane: sample --mc 16 against the exact convolution" "$mc16" 0.065

# The filter: every width is exact here, so it must beat Monte Carlo at 16
# rays from 1 ray per pixel, and fall with the rays.
for spp in 1 4 16; do
    "$BIN/sample" $S --spp $spp --receivers "$tmp/r.exr" --samples "$tmp/s$spp.slfs" -q
    "$BIN/builddb" "$tmp/s$spp.slfs" -o "$tmp/db$spp.raydb" -q
    "$BIN/reconstruct" "$tmp/db$spp.raydb" --receivers "$tmp/r.exr" -o "$tmp/v$spp.exr" -q
done
e1=$(rmse "$tmp/exact.exr" "$tmp/v1.exr")
e4=$(rmse "$tmp/exact.exr" "$tmp/v4.exr")
e16=$(rmse "$tmp/exact.exr" "$tmp/v16.exr")
echo "parallel plane, filter against the exact V: 1 spp $e1, 4 spp $e4, 16 spp $e16 (MC 16: $mc16)"
check_below "parallel plane: filter at 1 spp against the exact V (measured 0.0239)" "$e1" 0.03
check_below "parallel plane: filter at 1 spp beats Monte Carlo at 16" "$e1" "$mc16"
# Measured: 0.0239, 0.0081, 0.0025 (ratios 0.34 and 0.31: the nested
# post-stratification removes the light-coverage bias as the samples allow;
# with fixed 4 x 4 strata the error stalled at 0.0128 and 0.0084).
check_below "parallel plane: error falls from 1 to 4 spp (to under 0.5 times)" "$e4" "$(awk -v e="$e1" 'BEGIN { print 0.5 * e }')"
check_below "parallel plane: error falls from 4 to 16 spp (to under 0.5 times)" "$e16" "$(awk -v e="$e4" 'BEGIN { print 0.5 * e }')"
# At 16 spp the filter is within 1.5 times Monte Carlo at 1024 rays
# (measured 1.23 times: 0.0025 against 0.0021).
check_below "parallel plane: filter at 16 spp within 1.5 times Monte Carlo at 1024" "$e16" "$(awk -v e="$mc1024" 'BEGIN { print 1.5 * e }')"
exit $fail
