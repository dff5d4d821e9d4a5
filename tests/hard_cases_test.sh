#!/usr/bin/env bash
# Numerical hard cases (issue 4): each scene is rendered by the pipeline (4
# rays per pixel) and by stratified Monte Carlo (256 rays per pixel) at the
# same receivers; every output must be finite with V in [0, 1], and the error
# must stay within the bound stated per case. Scenes are generated here from
# one template so each case changes one thing.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-bin}
RES=${HARD_RESOLUTION:-96x96}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0

source tests/lib.sh
# stage NAME COMMAND...: runs one stage; on a non-zero exit says which and
# returns 1 (the caller then reports no figure).
stage() {
    local name=$1
    shift
    if ! "$@"; then echo "FAIL $name: $(basename "$1") exited non-zero" >&2; fail=1; return 1; fi
}

# scene NAME [key=value...]: writes $tmp/NAME.toml. Keys: s (scale), tx ty tz
# (translation), light_centre, light_normal, radius, profile, objects (extra
# [[object]] tables), camera_pos, camera_at.
scene() {
    local name=$1
    shift
    local s=1 tx=0 ty=0 tz=0 lc="0.2, 0.3, 4.0" ln="0.0, 0.0, -1.0" radius=0.5 profile=gaussian
    local cp="0.0, -4.0, 6.5" ca="0.0, 0.0, 0.0" objects=grids
    for kv in "$@"; do
        case $kv in
            s=*) s=${kv#s=} ;; tx=*) tx=${kv#tx=} ;; ty=*) ty=${kv#ty=} ;; tz=*) tz=${kv#tz=} ;;
            light_centre=*) lc=${kv#light_centre=} ;; light_normal=*) ln=${kv#light_normal=} ;;
            radius=*) radius=${kv#radius=} ;; profile=*) profile=${kv#profile=} ;;
            camera_pos=*) cp=${kv#camera_pos=} ;; camera_at=*) ca=${kv#camera_at=} ;;
            objects=*) objects=${kv#objects=} ;;
        esac
    done
    # Scale then translate every position (camera, light, geometry).
    map() { awk -v s="$s" -v tx="$tx" -v ty="$ty" -v tz="$tz" -F', *' \
        '{ printf "%.10g, %.10g, %.10g", $1 * s + tx, $2 * s + ty, $3 * s + tz }' <<<"$1"; }
    local r
    r=$(awk -v a="$radius" -v s="$s" 'BEGIN { printf "%.10g", a * s }')
    {
        echo "[camera]"
        echo "position = [$(map "$cp")]"
        echo "look_at = [$(map "$ca")]"
        echo "up = [0.0, 0.0, 1.0]"
        echo "fov = 40.0"
        echo "[light]"
        echo "centre = [$(map "$lc")]"
        echo "normal = [$ln]"
        echo "radius = $r"
        echo "profile = \"$profile\""
        echo "[[object]]"
        echo "type = \"plane\""
        echo "size = [12.0, 12.0]"
        echo "scale = $s"
        echo "translate = [$tx, $ty, $tz]"
        case $objects in
            grids | slope)
                for layer in "1.2 9 0.12 x" "2.0 7 0.14 y"; do
                    set -- $layer
                    echo "[[object]]"
                    echo "type = \"grid\""
                    echo "centre = [0.0, 0.0, $1]"
                    echo "size = [3.0, 3.0]"
                    echo "bars = $2"
                    echo "bar_width = $3"
                    echo "thickness = 0.03"
                    echo "direction = \"$4\""
                    echo "scale = $s"
                    echo "translate = [$tx, $ty, $tz]"
                done ;;&
            slope)  # a ramp rising through both grids' heights
                echo "[[object]]"
                echo "type = \"plane\""
                echo "centre = [0.0, 0.0, 0.0]"
                echo "size = [2.0, 6.0]"
                echo "rotate = [28.0, 0.0, 0.0]"
                echo "scale = $s"
                echo "translate = [$(map "1.2, 0.0, 1.3")]" ;;
            lid)  # an opaque lid over everything the camera sees
                echo "[[object]]"
                echo "type = \"plane\""
                echo "centre = [0.0, 0.0, 2.5]"
                echo "size = [40.0, 40.0]"
                echo "scale = $s"
                echo "translate = [$tx, $ty, $tz]" ;;
            none) ;;
        esac
    } >"$tmp/$name.toml"
}

# run NAME [reconstruct options]: ours (4 spp) and Monte Carlo (256 spp);
# sets RMSE to the RMSE of ours against it, or to "" if any stage failed.
# Called directly, never in $(...), so that a failure reaches $fail. Fails
# the run on NaN or V outside [0, 1] (reconstruct does not clamp V).
RMSE=
run() {
    local name=$1
    shift
    RMSE=
    rm -f "$tmp/$name.raydb" "$tmp/$name.exr"
    stage "$name: reference" "$BIN/sample" "$tmp/$name.toml" --resolution $RES --mc 256 \
        --receivers "$tmp/$name-r.exr" -o "$tmp/$name-ref.exr" -q || return 0
    stage "$name: sample" "$BIN/sample" "$tmp/$name.toml" --resolution $RES --spp 4 \
        --receivers "$tmp/$name-r.exr" --samples "$tmp/$name.slfs" -q || return 0
    stage "$name: builddb" "$BIN/builddb" "$tmp/$name.slfs" -o "$tmp/$name.raydb" -q || return 0
    stage "$name: reconstruct" "$BIN/reconstruct" "$tmp/$name.raydb" --receivers "$tmp/$name-r.exr" \
        -o "$tmp/$name.exr" -q "$@" || return 0
    if ! "$BIN/slf-compare" "$tmp/$name-ref.exr" "$tmp/$name.exr" --check >/dev/null; then
        echo "FAIL $name: non-finite output or V outside [0, 1]" >&2
        fail=1
    fi
    RMSE=$("$BIN/slf-compare" "$tmp/$name-ref.exr" "$tmp/$name.exr" --csv | cut -d, -f2) || RMSE=
}
# compare A B: RMSE of V between two images, "" if the comparison fails.
compare() { "$BIN/slf-compare" "$1" "$2" --csv 2>/dev/null | cut -d, -f2 || true; }

# Bounds are the figures measured at 96x96 on 2026-12-16 plus about 30%
# (with depth layers: base 0.0215, scale 1e-3 and 1e4 0.000076, translation
# 0.0036, tilted 0.0260, grazing 0.0082, tiny 0.0173, huge 0.0227, slope
# 0.0254, horizon 0.0373, bandlimit 0.01 0.0215 (the base's two thin grids
# give filters at their widest at either bandlimit), bandlimit 1000 0.101;
# one filter over the wedge gave base 0.0445, tiny 0.0436, horizon 0.0755,
# bandlimit 0.01 0.0696, 1000 0.160; on 2026-12-17 with nested strata and
# the grids' 0.01-deep bars gathered at 4 spp (PlaneMaxThickness), base
# 0.0211, scale 1e-3 0.00023 and 1e4 0.00017: the gather's box edges, which
# rounding moves across a sample, where the tables had none): loose enough for
# another machine's float rounding, tight enough that a broken stage or
# option fails (tests/mutants.sh shows which do).

# Baseline and scale and translation invariance: V must match the unscaled
# scene's to within noise (the samples are the same, so far less than it),
# and the Monte Carlo references must match exactly where the tracer is
# exact (scaling by a power of ten is not exact in binary; translation is
# traced relative to the scene's centre).
scene base
run base
check_below "base scene (two grids)" "$RMSE" 0.028
cp "$tmp/base-ref.exr" "$tmp/base-ref0.exr"
cp "$tmp/base.exr" "$tmp/base0.exr" 2>/dev/null || true
for variant in "scale 1e-3:s=1e-3:0.0003" "scale 1e4:s=1e4:0.0003" "translated by 1e4:tx=1e4 ty=-2e4 tz=5e3:0.005"; do
    label=${variant%%:*}
    rest=${variant#*:}
    bound=${rest##*:}
    scene v ${rest%:*}
    run v
    [[ -n $RMSE ]] && RMSE=$(compare "$tmp/base0.exr" "$tmp/v.exr")
    check_below "$label: V against the unscaled scene's" "$RMSE" "$bound"
done
check_below "translated by 1e4: Monte Carlo reference against the untranslated one" \
    "$(compare "$tmp/base-ref0.exr" "$tmp/v-ref.exr")" 1e-9

# The light: tilted 60 degrees, at grazing incidence, tiny, huge.
scene tilted light_centre="-3.2, 0.3, 2.6" light_normal="0.866, 0.0, -0.5"
run tilted
check_below "light tilted 60 degrees" "$RMSE" 0.034
scene grazing light_centre="-7.0, 0.0, 1.6" light_normal="0.985, 0.0, -0.17"
run grazing
check_below "light at grazing incidence" "$RMSE" 0.011
scene tiny radius=0.002
run tiny
check_below "tiny light (hard shadows)" "$RMSE" 0.023
scene huge radius=4.0
run huge
check_below "huge light" "$RMSE" 0.030

# Receivers rising into and through the occluder layers (d1 -> d2max, d1
# inside [d2min, d2max]).
scene slope objects=slope
run slope
check_below "receiver rising through the occluders" "$RMSE" 0.033

# Exact answers: nothing blocks (V = 1), everything blocks (V = 0).
scene lit objects=none
run lit
check_below "no occluder: V = 1 exactly" "$RMSE" 1e-9
scene dark objects=lid camera_pos="0.0, -3.0, 1.5" camera_at="0.0, 0.0, 0.0"
run dark
check_below "fully occluded: V = 0 exactly" "$RMSE" 1e-9

# Extreme footprints: the ground seen at grazing angles up to the horizon.
scene horizon camera_pos="0.0, -9.0, 0.4" camera_at="0.0, 5.0, 0.2"
run horizon
check_below "ground seen edge-on to the horizon" "$RMSE" 0.049

# Extreme bandlimits: valid images (checked in run), and errors at their
# measured values: a blur that is far too wide, and filters at the pixel.
run base --bandlimit 0.01
check_below "bandlimit 0.01" "$RMSE" 0.028
run base --bandlimit 1000
check_below "bandlimit 1000" "$RMSE" 0.13

exit $fail
