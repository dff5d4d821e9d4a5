#!/usr/bin/env bash
# make demo: the grid scene end to end. Renders a stratified Monte Carlo
# reference (1024 rays per pixel) at the receivers, our reconstruction from 1
# and 4 rays per pixel, and Monte Carlo at 16, 64 and 256 rays per pixel;
# prints each stage's time and every image's error against the reference;
# leaves EXR files and PNG previews in out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
RES=${1:-512x512}
SCENE=${SCENE:-scenes/grids.toml}
OUT=${OUT:-out/demo}
BIN=bin
mkdir -p "$OUT"

now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.2f", b - a }'; }
declare -A TIME

echo "== demo: $SCENE at $RES (outputs in $OUT/)"
t=$(now)
"$BIN/sample" "$SCENE" --resolution "$RES" --mc 1024 --seed 7919 --receivers "$OUT/receivers.exr" -o "$OUT/reference.exr" -q
TIME[reference]=$(elapsed "$t")
echo "reference: Monte Carlo 1024 rays per pixel (a seed of its own), ${TIME[reference]} s"

for spp in 1 4; do
    t=$(now)
    "$BIN/sample" "$SCENE" --resolution "$RES" --spp $spp --receivers "$OUT/receivers.exr" --samples "$OUT/samples$spp.bin"
    ts=$(elapsed "$t"); t=$(now)
    "$BIN/builddb" "$OUT/samples$spp.bin" -o "$OUT/db$spp.raydb"
    tb=$(elapsed "$t"); t=$(now)
    "$BIN/reconstruct" "$OUT/db$spp.raydb" --receivers "$OUT/receivers.exr" -o "$OUT/ours$spp.exr"
    tr=$(elapsed "$t")
    TIME[ours$spp]=$(awk -v a="$ts" -v b="$tb" -v c="$tr" 'BEGIN { printf "%.2f", a + b + c }')
    echo "ours, $spp ray(s) per pixel: sample $ts s, builddb $tb s, reconstruct $tr s, total ${TIME[ours$spp]} s"
done

for n in 16 64 256; do
    t=$(now)
    "$BIN/sample" "$SCENE" --resolution "$RES" --mc $n --receivers "$OUT/receivers.exr" -o "$OUT/mc$n.exr" -q
    TIME[mc$n]=$(elapsed "$t")
done

echo
echo "Error of V against the reference ($RES, $(nproc) cores):"
printf "  %-22s %9s %9s %9s %9s %10s\n" method "time (s)" rmse max p99 "frac>0.05"
for m in ours1 ours4 mc16 mc64 mc256; do
    case $m in
        ours*) label="ours, ${m#ours} spp" ;;
        mc*) label="Monte Carlo, ${m#mc} spp" ;;
    esac
    IFS=, read -r _ rmse max p99 frac _ < <("$BIN/slf-compare" "$OUT/reference.exr" "$OUT/$m.exr" --csv --check \
        --heatmap "$OUT/$m-error.png")
    printf "  %-22s %9s %9.4f %9.4f %9.4f %10.4f\n" "$label" "${TIME[$m]}" "$rmse" "$max" "$p99" "$frac"
    "$BIN/slf-png" "$OUT/$m.exr" "$OUT/$m-V.png"
done
"$BIN/slf-png" "$OUT/reference.exr" "$OUT/reference-V.png"
"$BIN/slf-png" "$OUT/reference.exr" "$OUT/reference-shaded.png" --rgb
"$BIN/slf-png" "$OUT/ours1.exr" "$OUT/ours1-shaded.png" --rgb
echo
echo "Pictures: $OUT/*-V.png (visible fraction), $OUT/*-shaded.png, $OUT/*-error.png (|error|, white = 0.1)"
