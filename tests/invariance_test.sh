#!/usr/bin/env bash
# Results that must not depend on how the work is split (issue 13), with
# default options: the same V, to the bit, from 1 and 2 threads (each tile is
# computed on its own, in a fixed order), and the same V within noise for
# tiles of 4, 8 and 16 pixels (a tile only shares the gather of its pixels'
# records; each filter's samples are its own). A tile-dependent image would
# show the tiles as blocks.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
RES=${INVARIANCE_RESOLUTION:-128x128}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0

source tests/lib.sh
metric() { "$BIN/slf-compare" "$1" "$2" --csv --check | cut -d, -f"$3"; }  # 2 rmse, 3 max

S=scenes/grids.toml
"$BIN/sample" $S --resolution $RES --spp 4 --receivers "$tmp/r.exr" --samples "$tmp/s.slfs" -q
"$BIN/builddb" "$tmp/s.slfs" -o "$tmp/db.raydb" -q
"$BIN/sample" $S --resolution $RES --mc 256 --seed 7919 --receivers "$tmp/r.exr" -o "$tmp/ref.exr" -q
for t in 1 2; do
    "$BIN/reconstruct" "$tmp/db.raydb" --receivers "$tmp/r.exr" -o "$tmp/t$t.exr" --threads $t -q
done
check_below "1 and 2 threads: largest difference in V" "$(metric "$tmp/t1.exr" "$tmp/t2.exr" 3)" 1e-30
for tile in 4 8 16; do
    "$BIN/reconstruct" "$tmp/db.raydb" --receivers "$tmp/r.exr" -o "$tmp/tile$tile.exr" --tile $tile -q
done
err8=$(metric "$tmp/ref.exr" "$tmp/tile8.exr" 2)
for tile in 4 16; do
    # Within noise: the images differ far less than either differs from the
    # reference (measured at 128x128 before the plane tables: tile 16
    # identical to tile 8, tile 4 an RMS 0.0004 apart, as the gather index is
    # sized for the tile and the cap's subset follows the records its cells
    # hold; with the tables over the whole database, 2026-12-17: 0 and 0).
    check_below "tile $tile against tile 8: RMS difference in V" "$(metric "$tmp/tile8.exr" "$tmp/tile$tile.exr" 2)" \
        "$(awk -v e="$err8" 'BEGIN { print 0.05 * e }')"
done
exit $fail
