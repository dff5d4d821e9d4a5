#!/usr/bin/env bash
# End to end on the grid scene (issue 2): sample -> builddb -> reconstruct
# from 1 ray per pixel must beat stratified Monte Carlo at 16 rays per pixel
# in RMSE against a 1024-ray reference at the same receivers; no NaN; V in
# [0, 1]. Also a sloped receiver under two occluder layers (the nearest-to-
# light validity rule) and the pipeline through pipes.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
RES=${E2E_RESOLUTION:-256x256}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0

rmse() { "$BIN/slf-compare" "$1" "$2" --csv --check | cut -d, -f2; }
less_than() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a < b) }'; }
check() {  # name, command...
    local name=$1
    shift
    if "$@"; then echo "PASS $name"; else echo "FAIL $name"; fail=1; fi
}

# Grid scene: ours at 1 spp against MC 16, both against MC 1024.
S=scenes/grids.toml
"$BIN/sample" $S --resolution $RES --mc 1024 --seed 7919 --receivers "$tmp/r.exr" -o "$tmp/ref.exr" -q
"$BIN/sample" $S --resolution $RES --mc 16 --receivers "$tmp/r.exr" -o "$tmp/mc16.exr" -q
"$BIN/sample" $S --resolution $RES --spp 1 --receivers "$tmp/r.exr" --samples - -q |
    "$BIN/builddb" - -o "$tmp/db.raydb" -q
"$BIN/reconstruct" "$tmp/db.raydb" --receivers "$tmp/r.exr" -o "$tmp/v.exr" -q
ours=$(rmse "$tmp/ref.exr" "$tmp/v.exr")
mc16=$(rmse "$tmp/ref.exr" "$tmp/mc16.exr")
echo "grids $RES: ours (1 spp) rmse $ours, Monte Carlo 16 spp rmse $mc16"
# Measured at 256x256 (2026-12-16, depth layers): 0.0233 against 0.0707
# (0.33 times; then 0.0113 at 4 spp, 0.0073 at 16; one filter over the wedge
# gave 0.0439, 0.0338, 0.0222); bounds with about 30% of room.
check "grids: 1-spp reconstruction under 0.45 times MC16's RMSE" \
    less_than "$ours" "$(awk -v e="$mc16" 'BEGIN { print 0.45 * e }')"
check "grids: 1-spp RMSE under 0.031" less_than "$ours" 0.031
# Own rays tallied or written as records (--own-rays): the same estimate,
# up to the float rounding of the tallies' light weights (SAMPLES.md 2.6),
# from a sample file a third the size. The default (auto) tallies at 1 spp
# (header flags bit 0) and writes records at 0.25 spp, where builddb's
# median would index some own rays.
flags() { od -An -tu4 -j36 -N4 "$1" | tr -d ' '; }
for mode in records tally; do
    "$BIN/sample" $S --resolution $RES --spp 1 --own-rays $mode --receivers "$tmp/r.exr" --samples "$tmp/$mode.slfs" -q
    "$BIN/builddb" "$tmp/$mode.slfs" -o "$tmp/$mode.raydb" -q
    "$BIN/reconstruct" "$tmp/$mode.raydb" --receivers "$tmp/r.exr" -o "$tmp/v$mode.exr" -q
done
diffmax=$("$BIN/slf-compare" "$tmp/vrecords.exr" "$tmp/vtally.exr" --csv | cut -d, -f3)
echo "grids $RES: tallied against recorded own rays: max difference $diffmax;" \
    "sample files $(stat -c %s "$tmp/tally.slfs") and $(stat -c %s "$tmp/records.slfs") bytes"
check "grids: tallied own rays give the recorded rays' image (max difference under 1e-6)" less_than "$diffmax" 1e-6
check "grids: the tally file is the smaller" test "$(stat -c %s "$tmp/tally.slfs")" -lt "$(stat -c %s "$tmp/records.slfs")"
"$BIN/sample" $S --resolution $RES --spp 1 --receivers "$tmp/r.exr" --samples "$tmp/auto1.slfs" -q
"$BIN/sample" $S --resolution $RES --spp 0.25 --receivers "$tmp/r.exr" --samples "$tmp/auto025.slfs" -q
check "grids: own rays tallied by default at 1 spp" test "$(flags "$tmp/tally.slfs")" = 1 -a "$(flags "$tmp/auto1.slfs")" = 1
check "grids: own rays recorded by default at 0.25 spp" test "$(flags "$tmp/auto025.slfs")" = 0

# More rays, lower error, with default options only (issue 9).
# E2E_CONVERGENCE=0 leaves it out: the sanitizer run (make test-sanitize)
# checks memory, not accuracy, and reconstruction from 16 spp takes two
# minutes under AddressSanitizer.
prev=$ours
for spp in $( ((${E2E_CONVERGENCE:-1})) && echo 4 16); do
    "$BIN/sample" $S --resolution $RES --spp $spp --receivers "$tmp/r.exr" --samples - -q |
        "$BIN/builddb" - -o "$tmp/db$spp.raydb" -q
    "$BIN/reconstruct" "$tmp/db$spp.raydb" --receivers "$tmp/r.exr" -o "$tmp/v$spp.exr" -q
    e=$(rmse "$tmp/ref.exr" "$tmp/v$spp.exr")
    echo "grids $RES: ours ($spp spp) rmse $e"
    check "grids: error falls to $spp spp (under 0.8 times the last; measured 0.49, 0.64)" \
        less_than "$e" "$(awk -v e="$prev" 'BEGIN { print 0.8 * e }')"
    prev=$e
done
check "grids: no NaN, V in [0, 1]" "$BIN/slf-compare" "$tmp/ref.exr" "$tmp/v.exr" --check

# A canopy (scenes/trees.toml): occluder depths without gaps, where one
# wedge over them all makes narrow filters. Slabs (reconstruct
# --layer-slabs, on by default from 4 spp) must beat it at 16 spp, and the
# error must fall from 4 to 16 spp to under 0.6 times (issue 9). Measured at
# 128x128 against 2048 rays: 4 spp 0.0285, 16 spp 0.0153; without slabs
# 0.0303 and 0.0215.
if ((${E2E_CONVERGENCE:-1})); then
    S=scenes/trees.toml
    "$BIN/sample" $S --resolution 128x128 --mc 2048 --seed 7919 --receivers "$tmp/tr.exr" -o "$tmp/tref.exr" -q
    for spp in 4 16; do
        "$BIN/sample" $S --resolution 128x128 --spp $spp --receivers "$tmp/tr.exr" --samples - -q |
            "$BIN/builddb" - -o "$tmp/tdb$spp.raydb" -q
        "$BIN/reconstruct" "$tmp/tdb$spp.raydb" --receivers "$tmp/tr.exr" -o "$tmp/tv$spp.exr" -q
    done
    "$BIN/reconstruct" "$tmp/tdb16.raydb" --receivers "$tmp/tr.exr" --layer-slabs off -o "$tmp/tv16off.exr" -q
    t4=$(rmse "$tmp/tref.exr" "$tmp/tv4.exr")
    t16=$(rmse "$tmp/tref.exr" "$tmp/tv16.exr")
    t16off=$(rmse "$tmp/tref.exr" "$tmp/tv16off.exr")
    echo "trees 128x128: ours 4 spp rmse $t4, 16 spp $t16 (one wedge, no slabs: $t16off)"
    check "trees: slabs beat one wedge at 16 spp (under 0.85 times)" \
        less_than "$t16" "$(awk -v e="$t16off" 'BEGIN { print 0.85 * e }')"
    check "trees: error falls from 4 to 16 spp to under 0.6 times" \
        less_than "$t16" "$(awk -v e="$t4" 'BEGIN { print 0.6 * e }')"
fi

# Rerunning with another bandlimit works from the same database.
"$BIN/reconstruct" "$tmp/db.raydb" --receivers "$tmp/r.exr" --bandlimit 8 -o "$tmp/v8.exr" -q
check "grids: --bandlimit 8 rerun is valid" "$BIN/slf-compare" "$tmp/ref.exr" "$tmp/v8.exr" --check

# Two occluder layers over a sloped receiver.
S=tests/scenes/layers.toml
"$BIN/sample" $S --mc 1024 --seed 7919 --receivers "$tmp/lr.exr" -o "$tmp/lref.exr" -q
"$BIN/sample" $S --mc 16 --receivers "$tmp/lr.exr" -o "$tmp/lmc16.exr" -q
"$BIN/sample" $S --spp 2 --receivers "$tmp/lr.exr" --samples "$tmp/ls.bin" -q
"$BIN/builddb" "$tmp/ls.bin" -o "$tmp/ldb.raydb" -q
"$BIN/reconstruct" "$tmp/ldb.raydb" --receivers "$tmp/lr.exr" -o "$tmp/lv.exr" -q
ours=$(rmse "$tmp/lref.exr" "$tmp/lv.exr")
mc16=$(rmse "$tmp/lref.exr" "$tmp/lmc16.exr")
echo "layers: ours (2 spp) rmse $ours, Monte Carlo 16 spp rmse $mc16"
check "layers: sloped receiver under two layers beats MC16" less_than "$ours" "$mc16"
check "layers: rmse below 0.015 (measured 0.0117)" less_than "$ours" 0.015

# An occluder read from an OBJ file (CGAL) casts its shadow.
S=tests/scenes/mesh.toml
"$BIN/sample" $S --mc 256 --seed 7919 --receivers "$tmp/mr.exr" -o "$tmp/mref.exr" -q
"$BIN/sample" $S --spp 4 --receivers "$tmp/mr.exr" --samples "$tmp/ms.bin" -q
occluded=$("$BIN/builddb" "$tmp/ms.bin" -o "$tmp/mdb.raydb" 2>&1 | sed -n 's/.* \([0-9]*\) occluded.*/\1/p')
echo "mesh: $occluded occluded samples"
check "mesh: the OBJ occluder blocks rays" test "${occluded:-0}" -gt 100
"$BIN/reconstruct" "$tmp/mdb.raydb" --receivers "$tmp/mr.exr" -o "$tmp/mv.exr" -q
ours=$(rmse "$tmp/mref.exr" "$tmp/mv.exr")
echo "mesh: ours (4 spp) rmse $ours against Monte Carlo 256"
check "mesh: reconstruction matches its reference (rmse < 0.018, measured 0.0136)" less_than "$ours" 0.018

exit $fail
