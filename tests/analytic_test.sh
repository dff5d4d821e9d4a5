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

# The axis-aligned filter (reconstruct --filter axis-aligned, Mehta et al.
# 2012) on the same databases, and with its adaptive rays (sample
# --rays-from). Measured: 16 spp 0.0183 (Monte Carlo 16: 0.0524), 64 spp
# 0.0112; adaptive from 4 spp (10.9 rays per pixel in all) 0.0253 against 4
# spp's own 0.0386.
"$BIN/sample" $S --spp 64 --receivers "$tmp/r.exr" --samples "$tmp/s64.slfs" -q
"$BIN/builddb" "$tmp/s64.slfs" -o "$tmp/db64.raydb" -q
for spp in 4 16 64; do
    "$BIN/reconstruct" "$tmp/db$spp.raydb" --receivers "$tmp/r.exr" -o "$tmp/aa$spp.exr" --filter axis-aligned -q
done
a4=$(rmse "$tmp/exact.exr" "$tmp/aa4.exr")
a16=$(rmse "$tmp/exact.exr" "$tmp/aa16.exr")
a64=$(rmse "$tmp/exact.exr" "$tmp/aa64.exr")
"$BIN/sample" $S --spp 4 --receivers "$tmp/r.exr" --samples "$tmp/sa.slfs" --rays-from "$tmp/aa4.exr" -q
"$BIN/builddb" "$tmp/sa.slfs" -o "$tmp/dba.raydb" -q
"$BIN/reconstruct" "$tmp/dba.raydb" --receivers "$tmp/r.exr" -o "$tmp/aaa.exr" --filter axis-aligned -q
aa=$(rmse "$tmp/exact.exr" "$tmp/aaa.exr")
echo "parallel plane, axis-aligned against the exact V: 4 spp $a4, 16 spp $a16, 64 spp $a64, adaptive from 4 spp $aa"
check_below "parallel plane: axis-aligned at 16 spp under 0.5 times Monte Carlo at 16" "$a16" "$(awk -v e="$mc16" 'BEGIN { print 0.5 * e }')"
check_below "parallel plane: axis-aligned error falls from 16 to 64 spp (to under 0.8 times)" "$a64" "$(awk -v e="$a16" 'BEGIN { print 0.8 * e }')"
check_below "parallel plane: axis-aligned with its adaptive rays beats its first pass (to under 0.8 times)" "$aa" "$(awk -v e="$a4" 'BEGIN { print 0.8 * e }')"
# Every pixel got at least the rays the first pass asked for.
"$PY" - "$tmp/sa.slfs" "$tmp/aa4.exr" <<'PYEOF' || fail=1
import sys
import numpy as np
sys.path.insert(0, "formats/python")
import slfformats as slf
f = slf.read_samples(sys.argv[1])
channels, _ = slf.read_exr_channels(sys.argv[2])
wanted = np.ceil(channels["diag.raysWanted"]).ravel()
# A pixel's rays: its records and its tally's (SAMPLES.md 2.6).
have = np.bincount(f.records["pixel"], minlength=wanted.size)
have += np.bincount(f.tallies["pixel"], weights=f.tallies["rays"], minlength=wanted.size).astype(have.dtype)
short = int(np.sum(have < wanted))
print("parallel plane: sample --rays-from: %d rays per pixel on average, %d pixels short of diag.raysWanted"
      % (round(have.mean()), short))
if short:
    print("FAIL: sample --rays-from left pixels short of diag.raysWanted")
    sys.exit(1)
PYEOF
# A file that asks for more than --spp 4096 would trace is refused, not
# allocated.
"$PY" - "$tmp/aa4.exr" "$tmp/greedy.exr" <<'PYEOF'
import sys
import numpy as np
sys.path.insert(0, "formats/python")
import slfformats as slf
channels, header = slf.read_exr_channels(sys.argv[1])
channels["diag.raysWanted"] = np.full_like(channels["diag.raysWanted"], 65536)
slf.write_exr_channels(sys.argv[2], channels, {k: v for k, v in header.items() if k.startswith("slf.")})
PYEOF
if "$BIN/sample" $S --spp 4 --receivers "$tmp/r2.exr" --samples "$tmp/sg.slfs" --rays-from "$tmp/greedy.exr" \
        -q 2>"$tmp/err"; then
    echo "FAIL: sample --rays-from took a file asking for 65536 rays per pixel"; fail=1
elif grep -q "rays in all, more than 4096 per pixel" "$tmp/err" && [[ ! -e $tmp/sg.slfs ]]; then
    echo "PASS sample --rays-from refuses a file asking for too many rays: $(cat "$tmp/err")"
else
    echo "FAIL: sample --rays-from on a greedy file: $(cat "$tmp/err")"; fail=1
fi
exit $fail
