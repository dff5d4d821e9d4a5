#!/usr/bin/env bash
# The paper's failure case (Fig. 18a, scenes/slits.toml): gratings whose
# shadows beat into a triangle wave outside the wedge. One sheared filter over
# the wedge (--depth-layers 1, the paper's) must be measurably wrong there;
# the default, a filter per grating multiplied per light cell, must be much
# better (it sees the beat); probes (sample --probe-spacing) must still flag
# what is left, and the refined run (sample --refine, own rays for the
# suspect pixels) must bring the error toward Monte Carlo's. On the grid
# scene, where the wedge holds, the same procedure must not make things worse.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
RES=${FAILURE_RESOLUTION:-128x128}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
rmse() { "$BIN/slf-compare" "$1" "$2" --csv --check | cut -d, -f2; }
less_than() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a < b) }'; }
check() {
    local name=$1
    shift
    if "$@"; then echo "PASS $name"; else echo "FAIL $name"; fail=1; fi
}

# run NAME SCENE: plain 1 spp, then probes + detection, then the refined run.
run() {
    local name=$1 scene=$2 d="$tmp/$1"
    mkdir -p "$d"
    "$BIN/sample" "$scene" --resolution "$RES" --mc 1024 --seed 7919 --receivers "$d/r.exr" -o "$d/ref.exr" -q
    "$BIN/sample" "$scene" --resolution "$RES" --mc 32 --receivers "$d/r.exr" -o "$d/mc32.exr" -q
    "$BIN/sample" "$scene" --resolution "$RES" --spp 1 --receivers "$d/r.exr" --samples "$d/s.slfs" -q
    "$BIN/builddb" "$d/s.slfs" -o "$d/db.raydb" -q
    "$BIN/reconstruct" "$d/db.raydb" --receivers "$d/r.exr" -o "$d/v.exr" -q
    "$BIN/reconstruct" "$d/db.raydb" --receivers "$d/r.exr" -o "$d/v1.exr" --depth-layers 1 -q
    # Pass 1: probes; reconstruct marks the suspect pixels (diag.suspect).
    "$BIN/sample" "$scene" --resolution "$RES" --spp 1 --probe-spacing 8 --receivers "$d/r.exr" \
        --samples "$d/sp.slfs" -q
    "$BIN/builddb" "$d/sp.slfs" -o "$d/dbp.raydb" -q
    "$BIN/reconstruct" "$d/dbp.raydb" --receivers "$d/r.exr" -o "$d/vp.exr" 2>"$d/vp.log"
    # "failure detection: P probes, F disagree with the filter; S suspect pixels, ..."
    probes=$(sed -n 's/.*failure detection: \([0-9]*\) probes.*/\1/p' "$d/vp.log")
    suspect=$(sed -n 's/.*; \([0-9]*\) suspect pixels.*/\1/p' "$d/vp.log")
    pixels=$(sed -n 's/^reconstruct: \([0-9]*\) receivers.*/\1/p' "$d/vp.log")
    suspectFraction=$(awk -v s="${suspect:-0}" -v p="${pixels:-0}" 'BEGIN { if (p > 0) print s / p; else print "none" }')
    # Pass 2: the same rays again plus own rays for the suspect pixels, kept
    # out of the grid (--indexed-per-pixel 1: only the shared ray is shared).
    "$BIN/sample" "$scene" --resolution "$RES" --spp 1 --probe-spacing 8 --refine "$d/vp.exr" \
        --receivers "$d/r.exr" --samples "$d/sq.slfs" -q
    "$BIN/builddb" "$d/sq.slfs" -o "$d/dbq.raydb" --indexed-per-pixel 1 -q
    "$BIN/reconstruct" "$d/dbq.raydb" --receivers "$d/r.exr" -o "$d/vq.exr" -q
    before=$(rmse "$d/ref.exr" "$d/v.exr")
    single=$(rmse "$d/ref.exr" "$d/v1.exr")
    after=$(rmse "$d/ref.exr" "$d/vq.exr")
    mc32=$(rmse "$d/ref.exr" "$d/mc32.exr")
    echo "$name $RES: rmse 1 spp $before (one filter over the wedge: $single), after detection and refinement" \
        "$after, Monte Carlo 32 spp $mc32;" \
        "${probes:-no} probes, suspect fraction $suspectFraction"
}

run slits scenes/slits.toml
# Measured at 128x128 (2026-12-16): one filter 0.135, depth layers 0.070,
# refined 0.061, Monte Carlo 32 0.034; 192 probes, suspect fraction 0.17.
check "slits: one filter over the wedge fails (rmse above 0.1)" less_than 0.1 "$single"
check "slits: depth layers at most 0.6 times one filter's error" \
    less_than "$before" "$(awk -v a="$single" 'BEGIN { print a * 0.6 }')"
check "slits: the default still fails (rmse above 1.5x Monte Carlo 32 spp)" \
    less_than "$(awk -v a="$mc32" 'BEGIN { print a * 1.5 }')" "$before"
check "slits: refinement lowers the error by 10%" less_than "$after" "$(awk -v a="$before" 'BEGIN { print a * 0.9 }')"
check "slits: refined error within 2x of Monte Carlo 32 spp" \
    less_than "$after" "$(awk -v a="$mc32" 'BEGIN { print a * 2 }')"

check "slits: probes found (measured 192 at 128x128)" test "${probes:-0}" -gt 100
check "slits: a tenth of the pixels suspect (measured 0.17)" less_than 0.1 "$suspectFraction"

run grids scenes/grids.toml
check "grids: refinement does not make it worse" less_than "$after" "$(awk -v a="$before" 'BEGIN { print a * 1.02 }')"
check "grids: probes found" test "${probes:-0}" -gt 100
check "grids: at most 65% of pixels suspect (measured 0.27)" less_than "$suspectFraction" 0.65

# Without probes, at 16 rays per pixel, every pixel has 16 rays of its own,
# all indexed: none is a probe, so detection flags and routes nothing
# (issue 9: it used to turn every pixel into a probe and route squares of
# pixels to their own 16-ray estimates).
d="$tmp/grids16"
mkdir -p "$d"
"$BIN/sample" scenes/grids.toml --resolution "$RES" --spp 16 --receivers "$d/r.exr" --samples "$d/s.slfs" -q
"$BIN/builddb" "$d/s.slfs" -o "$d/db.raydb" -q
"$BIN/reconstruct" "$d/db.raydb" --receivers "$d/r.exr" -o "$d/v.exr" 2>"$d/v.log"
# reconstruct prints its failure-detection line only when there are probes.
check "grids 16 spp without probes: no probe, nothing flagged" test "$(grep -c 'failure detection' "$d/v.log")" -eq 0
exit $fail
