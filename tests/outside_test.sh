#!/usr/bin/env bash
# Files from an outside writer (issue 11): tests/outside/writer.py, a numpy
# ray caster for a scene of its own written from the format specs, makes a
# correct pair of files and one pair for each mistake writers make
# (formats/SAMPLES.md section 10). The correct pair must pass bin/slf-check
# and reconstruct close to the writer's own Monte Carlo; each wrong pair must
# be refused by slf-check and by the pipeline with the message that names
# its mistake, or, where the format gives the file a meaning (d2 = d1: the
# ray reached its receiver), give exactly the correct pair's image.
#
#   PYTHON=build/pyenv/bin/python bash tests/outside_test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
PY=${PYTHON:-build/pyenv/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
source tests/lib.sh
check() {
    local name=$1
    shift
    if "$@"; then echo "PASS $name"; else echo "FAIL $name"; fail=1; fi
}

write() {  # write MISTAKE [extra writer options]
    local m=$1
    shift
    "$PY" tests/outside/writer.py --samples "$tmp/$m.slfs" --receivers "$tmp/$m.exr" --mistake "$m" "$@"
}
# pipeline MISTAKE: builddb and reconstruct; their messages in $tmp/MISTAKE.log.
pipeline() {
    local m=$1
    { "$BIN/builddb" -q "$tmp/$m.slfs" -o "$tmp/$m.raydb" &&
        "$BIN/reconstruct" -q "$tmp/$m.raydb" --receivers "$tmp/$m.exr" -o "$tmp/v-$m.exr"; } >"$tmp/$m.log" 2>&1
}
# refused MISTAKE TEXT: slf-check and the pipeline exit 1, both saying TEXT,
# and reconstruct writes nothing.
refused() {
    local m=$1 text=$2 status=0
    "$BIN/slf-check" "$tmp/$m.slfs" "$tmp/$m.exr" >"$tmp/$m.check" 2>&1 || status=$?
    check "$m: slf-check exits 1" test "$status" = 1
    check "$m: slf-check names the mistake ($text)" grep -qF -- "$text" "$tmp/$m.check"
    status=0
    pipeline "$m" || status=$?
    check "$m: the pipeline exits 1" test "$status" = 1
    check "$m: the pipeline names the mistake" grep -qF -- "$text" "$tmp/$m.log"
    check "$m: no image written" test ! -e "$tmp/v-$m.exr"
    if ! grep -qF -- "$text" "$tmp/$m.check" "$tmp/$m.log"; then cat "$tmp/$m.check" "$tmp/$m.log"; fi
}

# The correct pair: accepted as it is, close to the writer's own reference.
write none --reference "$tmp/ref.exr"
check "correct files: slf-check passes" "$BIN/slf-check" "$tmp/none.slfs" "$tmp/none.exr"
check "correct files: the pipeline runs" pipeline none
rmse=$("$BIN/slf-compare" "$tmp/ref.exr" "$tmp/v-none.exr" --csv | cut -d, -f2)
echo "correct outside files, 80x80 at 4 spp: rmse $rmse against the writer's 256-ray Monte Carlo"
# Measured 0.048 (sphere silhouettes seen as receivers hold most of it).
check_below "correct files: V within 0.06 of the writer's reference" "$rmse" 0.06

# Refused, each with the message that names its mistake.
for m in left-handed rotated-receiver-frame mirrored-records d2-from-receiver footprint-in-pixels euclidean-d1 \
    rows-from-bottom; do
    write "$m"
done
refused left-handed "light frame is left-handed (need e1 x e2 = n)"
refused rotated-receiver-frame "the same light in a different frame: e1 and e2 differ"
refused mirrored-records "x1, x2 look measured in a mirrored or rotated light frame"
refused d2-from-receiver "d2 is the depth of the hit nearest the light, measured from the light"
refused footprint-in-pixels "look given in pixels"
refused euclidean-d1 "d1 looks like the distance to the light's centre"
refused rows-from-bottom "the pixel index looks counted from the bottom row"
# The escape hatch for a pair a check misjudges: reconstruct --no-pair-checks
# skips them (here on a pair that is wrong, so the image is too).
check "reconstruct --no-pair-checks skips the pair checks" \
    "$BIN/reconstruct" -q "$tmp/mirrored-records.raydb" --receivers "$tmp/mirrored-records.exr" \
    -o "$tmp/v-skipped.exr" --no-pair-checks

# d2 = d1 means the ray reached its receiver (SAMPLES.md section 4): the
# same image as writing -1.
for m in unoccluded-as-d1 self-hits-as-d1; do
    write "$m"
    check "$m: slf-check passes, noting the records at their receiver" \
        bash -c "'$BIN/slf-check' '$tmp/$m.slfs' '$tmp/$m.exr' | grep -q 'reached their receiver and are read as unblocked'"
    check "$m: the pipeline runs" pipeline "$m"
    diff=$("$BIN/slf-compare" "$tmp/v-none.exr" "$tmp/v-$m.exr" --csv | cut -d, -f3)
    check "$m: the same V as the correct files (max difference $diff)" test "$diff" = 0
done

# Legal but poor: every pixel the same light points. A warning, not an error.
write shared-light-points
status=0
"$BIN/slf-check" "$tmp/shared-light-points.slfs" "$tmp/shared-light-points.exr" >"$tmp/shared.check" || status=$?
check "shared-light-points: slf-check passes (exit 0)" test "$status" = 0
check "shared-light-points: slf-check warns that pixels share light points" \
    grep -q "WARNING.*neighbouring pixels share light points" "$tmp/shared.check"
check "correct files: no stratification warning" bash -c "! '$BIN/slf-check' '$tmp/none.slfs' '$tmp/none.exr' | grep -q WARNING"
exit $fail
