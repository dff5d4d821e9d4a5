#!/usr/bin/env bash
# Measures the reconstruction choices quoted in README.md ("Measurements"):
# bandlimit, local against global bounds, post-stratification, per-pixel
# weights, near-field rays in the gather. A benchmark:
# prints figures, asserts nothing. Usage: bash tests/bench_ablations.sh [WxH]
set -euo pipefail
cd "$(dirname "$0")/.."
RES=${1:-256x256}
S=scenes/grids.toml
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
bin/sample $S --resolution $RES --mc 1024 --receivers $T/r.exr -o $T/ref.exr -q
for spp in 1 4; do
    bin/sample $S --resolution $RES --spp $spp --receivers $T/r.exr --samples $T/s$spp.bin -q
    bin/builddb $T/s$spp.bin -o $T/db$spp.raydb -q
done
run() {  # label spp reconstruct-options...
    local label=$1 spp=$2
    shift 2
    local t0 t1
    t0=$(date +%s.%N)
    bin/reconstruct $T/db$spp.raydb --receivers $T/r.exr -o $T/v.exr -q "$@"
    t1=$(date +%s.%N)
    printf "%-44s %6.2f s  " "$label ($RES, $spp spp)" "$(awk -v a=$t0 -v b=$t1 'BEGIN{print b-a}')"
    bin/slf-compare $T/ref.exr $T/v.exr
}
for b in 1 1.5 2 3 4; do run "bandlimit $b" 1 --bandlimit $b; done
for spp in 1 4; do
    run "default" $spp
    run "global bounds" $spp --bounds global
    run "no post-stratification (--light-strata 1)" $spp --light-strata 1
done
# Near-field rays also indexed (each pixel's rays still weighted as one):
bin/sample $S --resolution $RES --spp 1 --receivers $T/r.exr --samples $T/s1.bin -q
bin/builddb $T/s1.bin -o $T/db1.raydb -q --indexed-per-pixel 1000000
run "near-field rays also indexed" 1
