#!/usr/bin/env bash
# Samples from a third-party renderer (issue 5): Mitsuba 3 traces the
# receivers and the shadow rays of a scene (adapters/mitsuba/slf_mitsuba.py),
# bin/builddb and bin/reconstruct run on its files unchanged, and V must be as
# good as from our own sampler on the twin scene (tests/interop/make_scene.py
# writes the same OBJ meshes, camera and light as Mitsuba XML and as our
# TOML). The references are Monte Carlo at the same receivers: Mitsuba's own
# rays for the Mitsuba run, bin/sample --mc for ours; they must agree with
# each other too. Fails where Mitsuba cannot be installed (SLF_SKIP_INTEROP=1:
# skipped instead, saying why).
#
#   PYTHON=build/pyenv/bin/python bash tests/interop_test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
PY=${PYTHON:-build/pyenv/bin/python}
ADAPTER=adapters/mitsuba/slf_mitsuba.py
MC=${INTEROP_MC:-256}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0

# Without Mitsuba this test fails: it is the only reference that is not our
# own tracer. SLF_SKIP_INTEROP=1 turns that into a skip, for machines where
# pip cannot reach Mitsuba's wheels; CI never sets it.
no_mitsuba() {
    if [[ ${SLF_SKIP_INTEROP:-0} == 1 ]]; then
        echo "SKIP interop (SLF_SKIP_INTEROP=1): $1"
        exit 0
    fi
    echo "FAIL interop: $1 (set SLF_SKIP_INTEROP=1 to skip on a machine without Mitsuba)"
    exit 1
}
venv=$(dirname "$(dirname "$PY")")
if [[ -f $venv/.no-mitsuba ]]; then
    no_mitsuba "Mitsuba 3 could not be installed here: $(tr '\n' ' ' <"$venv/.no-mitsuba")"
fi
if ! why=$("$PY" -c 'import mitsuba' 2>&1); then
    no_mitsuba "cannot import mitsuba with $PY: $(tail -1 <<<"$why")"
fi

metric() { "$BIN/slf-compare" "$1" "$2" --csv | cut -d, -f"$3"; }  # 2 rmse, 3 max, 5 frac>0.05
less_than() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a < b) }'; }
check() {
    local name=$1
    shift
    if "$@"; then echo "PASS $name"; else echo "FAIL $name"; fail=1; fi
}
# slf-check, its report shown only when it fails.
slf_check() { "$BIN/slf-check" "$@" >"$tmp/check.log" 2>&1 || { cat "$tmp/check.log"; return 1; }; }
seconds() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.2f", b - a }'; }

# run_case NAME LIGHT RES SPP: both pipelines on one twin scene.
run_case() {
    local name=$1 light=$2 res=$3 spp=$4 d="$tmp/$1" t0
    mkdir -p "$d"
    "$PY" tests/interop/make_scene.py "$d" --light "$light" --resolution "$res"
    # Ours: bin/sample on the TOML twin.
    "$BIN/sample" "$d/scene.toml" --receivers "$d/r.exr" --mc "$MC" -o "$d/ref.exr" -q
    "$BIN/sample" "$d/scene.toml" --receivers "$d/r.exr" --mc 16 -o "$d/mc16.exr" -q
    "$BIN/sample" "$d/scene.toml" --receivers "$d/r.exr" --spp "$spp" --samples "$d/s.slfs" -q
    "$BIN/builddb" "$d/s.slfs" -o "$d/db.raydb" -q
    "$BIN/reconstruct" "$d/db.raydb" --receivers "$d/r.exr" -o "$d/v.exr" -q
    # Mitsuba: the adapter, then our stages unchanged (samples through a pipe).
    t0=$(date +%s.%N)
    "$PY" "$ADAPTER" "$d/scene.xml" --receivers "$d/mr.exr" --mc "$MC" -o "$d/mref.exr" -q
    local tref; tref=$(seconds "$t0")
    t0=$(date +%s.%N)
    "$PY" "$ADAPTER" "$d/scene.xml" --receivers "$d/mr.exr" --spp "$spp" --samples - -q |
        "$BIN/builddb" - -o "$d/mdb.raydb" -q
    local tsample; tsample=$(seconds "$t0")
    "$BIN/reconstruct" "$d/mdb.raydb" --receivers "$d/mr.exr" -o "$d/mv.exr" -q
    # The validator for outside writers passes both samplers' files.
    "$PY" "$ADAPTER" "$d/scene.xml" --receivers "$d/mr2.exr" --spp "$spp" --samples "$d/ms.slfs" -q
    check "$name: slf-check passes bin/sample's files" slf_check "$d/s.slfs" "$d/r.exr"
    check "$name: slf-check passes the Mitsuba adapter's files" slf_check "$d/ms.slfs" "$d/mr2.exr"
    check "$name: slf-check passes the Mitsuba adapter's database" slf_check "$d/mdb.raydb" "$d/mr.exr"

    local ours mits mc16 refs recv
    ours=$(metric "$d/ref.exr" "$d/v.exr" 2)
    mits=$(metric "$d/mref.exr" "$d/mv.exr" 2)
    mc16=$(metric "$d/ref.exr" "$d/mc16.exr" 2)
    refs=$(metric "$d/ref.exr" "$d/mref.exr" 2)
    # Receivers: positions agree to float precision wherever both have one.
    recv=$("$BIN/slf-compare" "$d/r.exr" "$d/mr.exr" --channel P.Z --csv | cut -d, -f3)
    echo "$name ($light light, ${res}x$res, $spp spp): rmse of V, Mitsuba-sampled $mits, ours $ours," \
        "Monte Carlo 16 spp $mc16; the two $MC-ray references differ by $refs;" \
        "max |P.Z| difference $recv; Mitsuba adapter: samples $tsample s, reference $tref s"
    check "$name: Mitsuba's receivers match ours (max |dP.Z| < 1e-3)" less_than "$recv" 1e-3
    check "$name: Mitsuba's and our Monte Carlo references agree (rmse < 0.005)" less_than "$refs" 0.005
    check "$name: Mitsuba-sampled V is valid (finite, in [0, 1])" "$BIN/slf-compare" "$d/mref.exr" "$d/mv.exr" --check
    check "$name: Mitsuba-sampled error within 10% of our sampler's" \
        less_than "$mits" "$(awk -v a="$ours" 'BEGIN { print a * 1.1 + 0.001 }')"
    check "$name: Mitsuba-sampled reconstruction beats Monte Carlo at 16 spp" less_than "$mits" "$mc16"
    check "$name: Mitsuba-sampled rmse below 0.05" less_than "$mits" 0.05
}

run_case disc disc 256 1
run_case rectangle rectangle 128 4

# A bad scene is refused with a message naming the file, and nothing written.
printf '<scene version="3.0.0"><shape type="sphere"/></scene>\n' >"$tmp/nolight.xml"
if msg=$("$PY" "$ADAPTER" "$tmp/nolight.xml" --receivers "$tmp/x.exr" --spp 1 --samples "$tmp/x.slfs" 2>&1); then
    check "adapter: a scene without an emitter is refused" false
else
    check "adapter: a scene without an emitter is refused, naming the file" grep -q "nolight.xml: the scene has 0 emitters" <<<"$msg"
fi
check "adapter: nothing written for a refused scene" test ! -e "$tmp/x.exr" -a ! -e "$tmp/x.slfs"
printf '<scene version="3.0.0"><emitter type="constant"/><shape type="sphere"/></scene>\n' >"$tmp/env.xml"
msg=$("$PY" "$ADAPTER" "$tmp/env.xml" --receivers "$tmp/x.exr" --mc 4 -o "$tmp/x.exr" 2>&1) && msg=accepted
check "adapter: an environment emitter is refused" grep -q "env.xml: the emitter is .*; it must be an area emitter" <<<"$msg"
msg=$("$PY" "$ADAPTER" "$tmp/none.xml" --receivers "$tmp/x.exr" --mc 4 -o "$tmp/x.exr" 2>&1) && msg=accepted
check "adapter: a missing scene file is named" grep -q "none.xml: no such scene file" <<<"$msg"
exit $fail
