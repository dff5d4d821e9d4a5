#!/usr/bin/env bash
# make bench (issue 10): the pipeline's times and peak memory on this
# machine. A benchmark: it prints figures and asserts nothing about time.
#
#   make bench                       grids and foliage at 1024x1024
#   BENCH_SCENES="grids" BENCH_RESOLUTION=512 make bench
#
# Per scene, at BENCH_RESOLUTION: sample, builddb and reconstruct at 1, 4
# and 16 rays per pixel (wall seconds, peak resident MB), sample's rays per
# second against `sample --mc 16` on the same receivers, reconstruct rerun
# with another --bandlimit, and reconstruct from 1 spp at half and twice
# the resolution (the scaling). Files go to BENCH_DIR (out/bench-pipeline).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
DIR=${BENCH_DIR:-out/bench-pipeline}
SCENES=${BENCH_SCENES:-grids foliage}
RES=${BENCH_RESOLUTION:-1024}
SPPS=${BENCH_SPPS:-1 4 16}
mkdir -p "$DIR"
command -v /usr/bin/time >/dev/null || { echo "bench: needs GNU time (apt-get install -y time)" >&2; exit 1; }

# timed CMD...: runs CMD, its stderr kept in $DIR/stderr.txt; sets WALL
# (seconds) and PEAK (MB). A failing stage stops the benchmark.
timed() {
    if ! /usr/bin/time -f "%e %M" -o "$DIR/time.txt" "$@" >/dev/null 2>"$DIR/stderr.txt"; then
        echo "bench: failed: $*" >&2
        cat "$DIR/stderr.txt" >&2
        exit 1
    fi
    read -r WALL kb <"$DIR/time.txt"
    PEAK=$((kb / 1024))
}
# Mrays/s as sample prints it ("N shadow rays in T s (X Mrays/s)").
rays_per_second() { sed -n 's/.*shadow rays in [0-9.]* s (\([0-9.]*\) Mrays\/s).*/\1/p' "$DIR/stderr.txt" | head -1; }

echo "bench: $(nproc) cores, $(date -u +%Y-%m-%d), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
for scene in $SCENES; do
    S=scenes/$scene.toml
    [[ -f $S ]] || { echo "bench: no scene $S" >&2; exit 1; }
    echo
    echo "== $scene, ${RES}x$RES"
    printf '%-6s %10s %8s %10s %10s %10s %10s\n' spp "sample s" Mrays/s "builddb s" "recon s" "recon MB" "rerun s"
    base=$DIR/$scene-$RES
    recon1=
    for spp in $SPPS; do
        timed "$BIN/sample" "$S" --resolution "${RES}x$RES" --spp "$spp" --receivers "$base.r.exr" \
            --samples "$base.s$spp.slfs"
        ts=$WALL rs=$(rays_per_second)
        timed "$BIN/builddb" "$base.s$spp.slfs" -o "$base.db$spp.raydb"
        tb=$WALL
        timed "$BIN/reconstruct" "$base.db$spp.raydb" --receivers "$base.r.exr" -o "$base.v$spp.exr"
        tr=$WALL pr=$PEAK
        [[ $spp == 1 ]] && recon1=$tr
        timed "$BIN/reconstruct" "$base.db$spp.raydb" --receivers "$base.r.exr" -o "$base.v$spp-b3.exr" --bandlimit 3
        printf '%-6s %10s %8s %10s %10s %10s %10s\n' "$spp" "$ts" "$rs" "$tb" "$tr" "$pr" "$WALL"
        rm -f "$base.s$spp.slfs"
    done
    timed "$BIN/sample" "$S" --resolution "${RES}x$RES" --receivers "$base.r.exr" --mc 16 -o "$base.mc16.exr"
    echo "sample --mc 16: $WALL s, $(rays_per_second) Mrays/s (reconstruct from 1 spp: ${recon1:-?} s)"
    for r in $((RES / 2)) $((RES * 2)); do
        b=$DIR/$scene-$r
        timed "$BIN/sample" "$S" --resolution "${r}x$r" --spp 1 --receivers "$b.r.exr" --samples "$b.s1.slfs"
        timed "$BIN/builddb" "$b.s1.slfs" -o "$b.db1.raydb"
        timed "$BIN/reconstruct" "$b.db1.raydb" --receivers "$b.r.exr" -o "$b.v1.exr"
        echo "reconstruct from 1 spp at ${r}x$r: $WALL s, peak $PEAK MB"
        rm -f "$b.s1.slfs" "$b.db1.raydb"
    done
done
