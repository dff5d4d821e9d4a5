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

less_than() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a < b) }'; }
report() {  # name rmse bound
    if less_than "$2" "$3"; then echo "PASS $1: rmse $2 < $3"; else echo "FAIL $1: rmse $2 >= $3"; fail=1; fi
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
# prints the RMSE of ours against it; fails the run on NaN or V outside [0, 1].
run() {
    local name=$1
    shift
    "$BIN/sample" "$tmp/$name.toml" --resolution $RES --mc 256 --receivers "$tmp/$name-r.exr" -o "$tmp/$name-ref.exr" -q
    "$BIN/sample" "$tmp/$name.toml" --resolution $RES --spp 4 --receivers "$tmp/$name-r.exr" --samples - -q |
        "$BIN/builddb" - -o "$tmp/$name.raydb" -q
    "$BIN/reconstruct" "$tmp/$name.raydb" --receivers "$tmp/$name-r.exr" -o "$tmp/$name.exr" -q "$@"
    if ! "$BIN/slf-compare" "$tmp/$name-ref.exr" "$tmp/$name.exr" --check >/dev/null; then
        echo "FAIL $name: non-finite output or V outside [0, 1]" >&2
        fail=1
    fi
    "$BIN/slf-compare" "$tmp/$name-ref.exr" "$tmp/$name.exr" --csv | cut -d, -f2
}

# Baseline and scale and translation invariance: V must match the unscaled
# scene's to within noise (the samples are the same, so far less than it).
scene base
base=$(run base)
report "base scene (two grids)" "$base" 0.05
for variant in "scale 1e-3:s=1e-3" "scale 1e4:s=1e4" "translated by 1e4:tx=1e4 ty=-2e4 tz=5e3"; do
    label=${variant%%:*}
    scene v ${variant#*:}
    run v >/dev/null
    drift=$("$BIN/slf-compare" "$tmp/base.exr" "$tmp/v.exr" --csv | cut -d, -f2)
    report "$label: V against the unscaled scene's" "$drift" 0.01
done

# The light: tilted 60 degrees, at grazing incidence, tiny, huge.
scene tilted light_centre="-3.2, 0.3, 2.6" light_normal="0.866, 0.0, -0.5"
report "light tilted 60 degrees" "$(run tilted)" 0.06
scene grazing light_centre="-7.0, 0.0, 1.6" light_normal="0.985, 0.0, -0.17"
report "light at grazing incidence" "$(run grazing)" 0.06
scene tiny radius=0.002
report "tiny light (hard shadows)" "$(run tiny)" 0.08
scene huge radius=4.0
report "huge light" "$(run huge)" 0.05

# Receivers rising into and through the occluder layers (d1 -> d2max, d1
# inside [d2min, d2max]).
scene slope objects=slope
report "receiver rising through the occluders" "$(run slope)" 0.06

# Exact answers: nothing blocks (V = 1), everything blocks (V = 0).
scene lit objects=none
report "no occluder: V = 1 exactly" "$(run lit)" 1e-9
scene dark objects=lid camera_pos="0.0, -3.0, 1.5" camera_at="0.0, 0.0, 0.0"
report "fully occluded: V = 0 exactly" "$(run dark)" 1e-9

# Extreme footprints: the ground seen at grazing angles up to the horizon.
scene horizon camera_pos="0.0, -9.0, 0.4" camera_at="0.0, 5.0, 0.2"
report "ground seen edge-on to the horizon" "$(run horizon)" 0.08

# Extreme bandlimits: valid images, bounded error.
run base --bandlimit 0.01 >/dev/null
report "bandlimit 0.01" "$("$BIN/slf-compare" "$tmp/base-ref.exr" "$tmp/base.exr" --csv | cut -d, -f2)" 0.3
run base --bandlimit 1000 >/dev/null
report "bandlimit 1000" "$("$BIN/slf-compare" "$tmp/base-ref.exr" "$tmp/base.exr" --csv | cut -d, -f2)" 0.3

exit $fail
