#!/usr/bin/env bash
# Command-line behaviour of the five tools: help and usage errors, refusal of
# bad input files, the pipeline through pipes, and clean-up on SIGTERM.
#
#   make all && bash tests/cli_test.sh      (make test runs it)
#
# Prints one line per check, "PASS name" or "FAIL name: why" (with the
# tool's stderr below a failure), then a summary; exits 1 if any check failed.
# Exit status conventions checked here: 0 success, 1 bad input or runtime
# error, 2 usage error. A refused run must leave no output file behind, not
# even a temporary .NAME.tmp.XXXXXX one.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

BIN=${BIN:-bin}
SCENE=tests/scenes/parallel.toml
TOOLS=(sample builddb reconstruct slf-compare slf-png slf-check)
for t in "${TOOLS[@]}"; do
    if [[ ! -x $BIN/$t ]]; then
        echo "cli_test: $BIN/$t is missing; run 'make all' first" >&2
        exit 1
    fi
done
[[ -f $SCENE ]] || { echo "cli_test: $SCENE is missing" >&2; exit 1; }

TMP=$(mktemp -d "${TMPDIR:-/tmp}/cli_test.XXXXXX")
BGPID=""
cleanup() {
    if [[ -n $BGPID ]]; then kill -KILL "$BGPID" 2>/dev/null; wait "$BGPID" 2>/dev/null; fi
    rm -rf "$TMP"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

IN=$TMP/in    # inputs made by the checks
O=$TMP/out    # output directory: emptied before each check
mkdir -p "$IN" "$O"
LIMIT=${CLI_TEST_TIMEOUT:-120}   # seconds any one command may run

PASSED=0
FAILED=0
FAILED_NAMES=()

pass() {
    PASSED=$((PASSED + 1))
    echo "PASS $1"
}
fail() {
    FAILED=$((FAILED + 1))
    FAILED_NAMES+=("$1")
    echo "FAIL $1: $2"
    if [[ -s $TMP/err ]]; then sed -n '1,6s/^/    stderr: /p' "$TMP/err"; fi
}
result() {  # result NAME WHY: PASS if WHY is empty
    if [[ -z $2 ]]; then pass "$1"; else fail "$1" "${2%; }"; fi
}

fresh_out() {
    rm -rf "$O"
    mkdir -p "$O"
}

# Runs a command (under a time limit) or a shell function of this script with
# stdin from /dev/null; stdout goes to $TMP/stdout, stderr to $TMP/err, the
# exit status to RC.
run() {
    if declare -F "$1" >/dev/null; then
        "$@" </dev/null >"$TMP/stdout" 2>"$TMP/err"
    else
        timeout "$LIMIT" "$@" </dev/null >"$TMP/stdout" 2>"$TMP/err"
    fi
    RC=$?
}

# expect NAME STATUS [--err TEXT]... [--out TEXT]... [--err-re REGEX]...
#        [--no-output] -- COMMAND...
# Runs COMMAND in an emptied $O and checks its exit status, that stderr
# (stdout) contains each TEXT literally (each REGEX as an extended regular
# expression), and with --no-output that $O is still empty afterwards.
expect() {
    local name=$1 want=$2
    shift 2
    local -a errHas=() outHas=() errRe=()
    local noOutput=0
    while (($#)) && [[ $1 != -- ]]; do
        case $1 in
            --err) errHas+=("$2"); shift 2 ;;
            --out) outHas+=("$2"); shift 2 ;;
            --err-re) errRe+=("$2"); shift 2 ;;
            --no-output) noOutput=1; shift ;;
            *) echo "cli_test: bad expect option $1" >&2; exit 3 ;;
        esac
    done
    shift
    fresh_out
    run "$@"
    local why="" s
    [[ $RC == "$want" ]] || why+="exit status $RC, expected $want; "
    for s in "${errHas[@]}"; do grep -qF -- "$s" "$TMP/err" || why+="stderr does not mention '$s'; "; done
    for s in "${errRe[@]}"; do grep -qE -- "$s" "$TMP/err" || why+="stderr does not match /$s/; "; done
    for s in "${outHas[@]}"; do grep -qF -- "$s" "$TMP/stdout" || why+="stdout does not contain '$s'; "; done
    if ((noOutput)) && [[ -n $(ls -A "$O") ]]; then
        why+="left files behind: $(cd "$O" && ls -A | tr '\n' ' '); "
    fi
    result "$name" "$why"
}

# First bytes of a file as lower-case hex without spaces.
magic() { od -An -tx1 -N"$2" "$1" 2>/dev/null | tr -d ' \n'; }

# Temporary outputs (.NAME.tmp.XXXXXX) left in a directory.
leftover_tmp() { find "$1" -maxdepth 1 -name '.*.tmp.*' -printf '%f ' 2>/dev/null; }

# Makes an input with the tools; a failure here is reported as a failed check.
make_input() {
    local name=$1
    shift
    run "$@"
    if ((RC != 0)); then
        fail "setup: $name" "exit status $RC"
        return 1
    fi
    return 0
}

EXR_MAGIC=762f3101
RAYDB_MAGIC=89534c46440d0a1a
SAMPLES_MAGIC=89534c46530d0a1a
PNG_MAGIC=89504e470d0a1a0a

# ---------------------------------------------------------------- help
for t in "${TOOLS[@]}"; do
    fresh_out
    run "$BIN/$t" --help
    why=""
    ((RC == 0)) || why+="exit status $RC, expected 0; "
    head -n 1 "$TMP/stdout" | grep -qE "^usage: $t " || why+="first line of stdout is not 'usage: $t ...'; "
    result "help: $t --help prints usage on stdout, exit 0" "$why"
done

# ---------------------------------------------------------------- unknown options
# With all required arguments present: the option must be named.
expect "unknown option: sample" 2 --err --no-such-option --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin" --no-such-option
expect "unknown option: builddb" 2 --err --no-such-option --no-output -- \
    "$BIN/builddb" "$IN/none.bin" -o "$O/db.raydb" --no-such-option
expect "unknown option: reconstruct" 2 --err --no-such-option --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr" -o "$O/v.exr" --no-such-option
expect "unknown option: slf-compare" 2 --err --no-such-option --no-output -- \
    "$BIN/slf-compare" "$IN/a.exr" "$IN/b.exr" --no-such-option
expect "unknown option: slf-png" 2 --err --no-such-option --no-output -- \
    "$BIN/slf-png" "$IN/a.exr" "$O/a.png" --no-such-option
expect "unknown option: slf-check" 2 --err --no-such-option --no-output -- \
    "$BIN/slf-check" "$IN/none.bin" "$IN/none.exr" --no-such-option
# The grid options of the 1.0 database are gone (formats/RAYDB.md section 7).
for opt in "--grid 4x4" "--cell-occupancy 3" "--light-cells 1x1" "--seed 2"; do
    expect "removed option: builddb ${opt%% *}" 2 --err "${opt%% *}" --no-output -- \
        "$BIN/builddb" "$IN/none.bin" -o "$O/db.raydb" $opt
done
# Alone: the unknown option is the mistake to report, not the missing arguments.
for t in "${TOOLS[@]}"; do
    expect "unknown option alone: $t --no-such-option" 2 --err --no-such-option --no-output -- \
        "$BIN/$t" --no-such-option
done

# ---------------------------------------------------------------- missing arguments
for t in "${TOOLS[@]}"; do
    expect "missing arguments: $t with none" 2 --err required --no-output -- "$BIN/$t"
done
expect "missing arguments: sample without --receivers" 2 --err --receivers --no-output -- \
    "$BIN/sample" "$SCENE" --spp 1 --samples "$O/s.bin"
expect "missing arguments: builddb without -o" 2 --err --output --no-output -- \
    "$BIN/builddb" "$IN/none.bin"
expect "missing arguments: reconstruct without --receivers" 2 --err --receivers --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" -o "$O/v.exr"
expect "missing arguments: reconstruct without -o" 2 --err --output --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr"
expect "missing arguments: slf-compare with one image" 2 --err required --no-output -- \
    "$BIN/slf-compare" "$IN/a.exr"
expect "missing arguments: slf-png without output" 2 --err required --no-output -- \
    "$BIN/slf-png" "$IN/a.exr"
expect "missing arguments: slf-check without receivers" 2 --err required --no-output -- \
    "$BIN/slf-check" "$IN/a.slfs"

# ---------------------------------------------------------------- contradictory options
expect "contradiction: sample --spp with --mc" 2 --err --spp --err --mc --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --spp 1 --mc 4 --samples "$O/s.bin" -o "$O/v.exr"
expect "bad value: sample --own-rays" 2 --err --own-rays --err "auto, tally or records" --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --spp 1 --own-rays some --samples "$O/s.bin"
expect "contradiction: sample --own-rays with --mc" 2 --err --own-rays --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --mc 4 --own-rays tally -o "$O/v.exr"
expect "contradiction: sample --spp without --samples" 2 --err --samples --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --spp 1
expect "contradiction: sample --mc without -o" 2 --err -o --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --mc 4
expect "contradiction: sample with neither --spp nor --mc" 2 --err --spp --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --samples "$O/s.bin"
expect "contradiction: reconstruct --bandlimit 0" 2 --err --bandlimit --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr" -o "$O/v.exr" --bandlimit 0
expect "bad value: reconstruct --depth-layers 9" 2 --err --depth-layers --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr" -o "$O/v.exr" --depth-layers 9
expect "bad value: reconstruct --depth-layers x" 2 --err --depth-layers --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr" -o "$O/v.exr" --depth-layers x
expect "bad value: reconstruct --lattice 5" 2 --err --lattice --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr" -o "$O/v.exr" --lattice 5
expect "bad value: reconstruct --lattice-tolerance -1" 2 --err --lattice-tolerance --no-output -- \
    "$BIN/reconstruct" "$IN/none.raydb" --receivers "$IN/none.exr" -o "$O/v.exr" --lattice-tolerance -1
expect "contradiction: slf-png --channel with --rgb" 2 --err --rgb --no-output -- \
    "$BIN/slf-png" "$IN/a.exr" "$O/a.png" --channel V --rgb

# ---------------------------------------------------------------- bad scenes
# sample with a sparse run into $O; nothing may appear there on failure.
sample_sparse() { timeout "$LIMIT" "$BIN/sample" "$1" -q --resolution 16x16 --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin"; }

expect "bad scene: nonexistent file" 1 --err "$IN/no-such-scene.toml" --no-output -- \
    sample_sparse "$IN/no-such-scene.toml"

# TOML syntax error on line 3: the table header lacks its ']'.
{
    echo "seed = 1"
    echo ""
    echo "[camera"
    sed -n '/^\[camera\]/,$p' "$SCENE" | tail -n +2
} >"$IN/syntax.toml"
expect "bad scene: TOML syntax error (file:line:column)" 1 --err "$IN/syntax.toml:3:" \
    --err-re "syntax\.toml:3:[0-9]+: " --no-output -- sample_sparse "$IN/syntax.toml"

# Unknown keys: in [camera], in [light], at the top level, in an [[object]].
add_after() {  # add_after PATTERN LINE OUT: copy of $SCENE with LINE after the first PATTERN line
    awk -v pat="$1" -v add="$2" '{ print } !done && $0 ~ pat { print add; done = 1 }' "$SCENE" >"$3"
}
line_of() { grep -n -m1 -F -- "$1" "$2" | cut -d: -f1; }
add_after '^fov' 'zoom = 2.0' "$IN/unknown-camera.toml"
n=$(line_of 'zoom' "$IN/unknown-camera.toml")
expect "bad scene: unknown key in [camera] (file:line:column, key)" 1 \
    --err "$IN/unknown-camera.toml:$n:1:" --err zoom --no-output -- sample_sparse "$IN/unknown-camera.toml"
add_after '^radius' 'colour = [1.0, 0.9, 0.8]' "$IN/unknown-light.toml"
n=$(line_of 'colour' "$IN/unknown-light.toml")
expect "bad scene: unknown key in [light] (file:line:column, key)" 1 \
    --err "$IN/unknown-light.toml:$n:1:" --err colour --no-output -- sample_sparse "$IN/unknown-light.toml"
{ echo "gamma = 2.2"; cat "$SCENE"; } >"$IN/unknown-top.toml"
expect "bad scene: unknown top-level key (file:line:column, key)" 1 \
    --err "$IN/unknown-top.toml:1:1:" --err gamma --no-output -- sample_sparse "$IN/unknown-top.toml"
add_after '^bars' 'spacing = 0.3' "$IN/unknown-object.toml"
n=$(line_of 'spacing' "$IN/unknown-object.toml")
expect "bad scene: unknown key in [[object]] (file:line:column, key)" 1 \
    --err "$IN/unknown-object.toml:$n:1:" --err spacing --no-output -- sample_sparse "$IN/unknown-object.toml"

# A value of the wrong type.
sed 's/^fov = .*/fov = "wide"/' "$SCENE" >"$IN/badtype.toml"
n=$(line_of 'fov' "$IN/badtype.toml")
expect "bad scene: value of the wrong type (file:line:column)" 1 \
    --err "$IN/badtype.toml:$n:" --err fov --no-output -- sample_sparse "$IN/badtype.toml"

# A mesh object whose file does not exist (relative to the scene file).
{ cat "$SCENE"; printf '\n[[object]]\ntype = "mesh"\nfile = "no-such-mesh.obj"\n'; } >"$IN/mesh.toml"
n=$(line_of 'no-such-mesh' "$IN/mesh.toml")
expect "bad scene: missing mesh file" 1 --err "$IN/mesh.toml:$n:" --err "$IN/no-such-mesh.obj" \
    --no-output -- sample_sparse "$IN/mesh.toml"

# A directory is not a scene file.
mkdir -p "$IN/scene-dir.toml"
expect "bad scene: a directory" 1 --err "$IN/scene-dir.toml" --err directory --no-output -- \
    sample_sparse "$IN/scene-dir.toml"

# An unwritable second output: the run fails, and must not leave the first
# (receivers) output behind as if it had succeeded.
expect "bad output: sample --samples in a missing directory leaves nothing" 1 --err "$O/missing-dir/s.bin" \
    --no-output -- "$BIN/sample" "$SCENE" -q --resolution 16x16 --receivers "$O/r.exr" --spp 1 \
    --samples "$O/missing-dir/s.bin"

# ---------------------------------------------------------------- inputs for the later checks
SETUP_OK=1
make_input "sample 16x16" "$BIN/sample" "$SCENE" -q --resolution 16x16 --spp 1 \
    --receivers "$IN/r16.exr" --samples "$IN/s16.bin" || SETUP_OK=0
make_input "builddb 16x16" "$BIN/builddb" -q "$IN/s16.bin" -o "$IN/db16.raydb" || SETUP_OK=0
make_input "sample 24x16" "$BIN/sample" "$SCENE" -q --resolution 24x16 --spp 1 \
    --receivers "$IN/r24x16.exr" --samples "$IN/s24x16.bin" || SETUP_OK=0
# The same scene with a bigger light.
sed 's/^radius = .*/radius = 0.7/' "$SCENE" >"$IN/light.toml"
if cmp -s "$SCENE" "$IN/light.toml"; then fail "setup: light.toml" "no 'radius = ' line in $SCENE"; SETUP_OK=0; fi
make_input "sample other light" "$BIN/sample" "$IN/light.toml" -q --resolution 16x16 --spp 1 \
    --receivers "$IN/rlight.exr" --samples "$IN/slight.bin" || SETUP_OK=0
make_input "builddb other light" "$BIN/builddb" -q "$IN/slight.bin" -o "$IN/dblight.raydb" || SETUP_OK=0
make_input "reconstruct 16x16" "$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" \
    -o "$IN/v16.exr" || SETUP_OK=0
if ((SETUP_OK)) && [[ $(magic "$IN/s16.bin" 8) != "$SAMPLES_MAGIC" ]]; then
    fail "setup: sample file magic" "$IN/s16.bin starts with $(magic "$IN/s16.bin" 8)"
fi

# Failure detection: --refine takes a reconstruct output of the same image.
expect "refine: a file without diag.suspect is refused, naming it" 1 --err "$IN/r16.exr" --err diag.suspect \
    --no-output -- "$BIN/sample" "$SCENE" -q --resolution 16x16 --receivers "$O/r.exr" --spp 1 \
    --samples "$O/s.bin" --refine "$IN/r16.exr"
expect "refine: a reconstruct output of another size is refused" 1 --err "$IN/v16.exr" --err 16x16 --no-output -- \
    "$BIN/sample" "$SCENE" -q --resolution 24x16 --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin" \
    --refine "$IN/v16.exr"
expect "refine: probes and refinement with the 16x16 output" 0 -- \
    "$BIN/sample" "$SCENE" -q --resolution 16x16 --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin" \
    --probe-spacing 4 --refine "$IN/v16.exr"
# Diagnostics: by default only the channels other tools read; --diagnostics
# adds the rest, and the image is the same.
expect "reconstruct: no diag.samples without --diagnostics" 1 --err diag.samples --no-output -- \
    "$BIN/slf-compare" "$IN/v16.exr" "$IN/v16.exr" --channel diag.samples
expect "reconstruct: diag.suspect by default (sample --refine reads it)" 0 -- \
    "$BIN/slf-compare" "$IN/v16.exr" "$IN/v16.exr" --channel diag.suspect
make_input "reconstruct 16x16 --diagnostics" "$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" \
    -o "$IN/v16diag.exr" --diagnostics || SETUP_OK=0
for c in samples visited primalScale d2min d2max blend own widened layers interpolated suspect routed; do
    expect "reconstruct --diagnostics: diag.$c" 0 -- \
        "$BIN/slf-compare" "$IN/v16diag.exr" "$IN/v16diag.exr" --channel "diag.$c"
done
expect "reconstruct --diagnostics: the same V" 0 --out "rmse 0.00000  max 0.00000" -- \
    "$BIN/slf-compare" "$IN/v16diag.exr" "$IN/v16.exr"
# Adaptive rays: --rays-from takes a reconstruct --filter axis-aligned output.
make_input "reconstruct 16x16 axis-aligned" "$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" \
    -o "$IN/aa16.exr" --filter axis-aligned || SETUP_OK=0
expect "rays-from: a sheared output (no diag.raysWanted) is refused, naming it" 1 --err "$IN/v16.exr" \
    --err diag.raysWanted --no-output -- "$BIN/sample" "$SCENE" -q --resolution 16x16 --receivers "$O/r.exr" \
    --spp 1 --samples "$O/s.bin" --rays-from "$IN/v16.exr"
expect "rays-from: an output of another size is refused" 1 --err "$IN/aa16.exr" --err 16x16 --no-output -- \
    "$BIN/sample" "$SCENE" -q --resolution 24x16 --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin" \
    --rays-from "$IN/aa16.exr"
expect "rays-from: the axis-aligned output of the same image" 0 --err adaptive -- \
    "$BIN/sample" "$SCENE" --resolution 16x16 --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin" \
    --rays-from "$IN/aa16.exr"
expect "rays-from: an output for another light is refused" 1 --err "$IN/aa16.exr" --err "another light" --no-output -- \
    "$BIN/sample" "$IN/light.toml" -q --resolution 16x16 --receivers "$O/r.exr" --spp 1 --samples "$O/s.bin" \
    --rays-from "$IN/aa16.exr"
expect "contradiction: reconstruct --aa-max-rays nan" 2 --err --aa-max-rays --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --filter axis-aligned --aa-max-rays nan
expect "contradiction: reconstruct --aa-max-radius nan" 2 --err --aa-max-radius --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --filter axis-aligned --aa-max-radius nan
expect "contradiction: reconstruct --own-depth-spread nan" 2 --err --own-depth-spread --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --own-depth-spread nan
expect "contradiction: sample --rays-from with --mc" 2 --err --rays-from --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --mc 4 -o "$O/v.exr" --rays-from "$IN/aa16.exr"
expect "contradiction: reconstruct --filter box" 2 --err --filter --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --filter box
expect "contradiction: reconstruct --aa-mu 0.5" 2 --err --aa-mu --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --filter axis-aligned --aa-mu 0.5
expect "contradiction: sample --probe-spacing with --mc" 2 --err --probe-spacing --no-output -- \
    "$BIN/sample" "$SCENE" --receivers "$O/r.exr" --mc 4 -o "$O/v.exr" --probe-spacing 8
expect "contradiction: reconstruct --detect-threshold 2" 2 --err --detect-threshold --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --detect-threshold 2

: >"$IN/empty.bin"
head -c 1000 "$IN/s16.bin" >"$IN/truncated.bin"      # inside the records
head -c 100 "$IN/s16.bin" >"$IN/truncated-header.bin" # inside the header
{ printf 'NOTMAGIC'; tail -c +9 "$IN/s16.bin"; } >"$IN/badmagic.bin"
head -c 3000 "$IN/db16.raydb" >"$IN/truncated.raydb"

# ---------------------------------------------------------------- bad inputs: builddb
expect "bad input: builddb on an empty file" 1 --err "$IN/empty.bin" --no-output -- \
    "$BIN/builddb" "$IN/empty.bin" -o "$O/db.raydb"
expect "bad input: builddb on a truncated sample file" 1 --err "$IN/truncated.bin" --no-output -- \
    "$BIN/builddb" "$IN/truncated.bin" -o "$O/db.raydb"
expect "bad input: builddb on a sample file truncated in the header" 1 --err "$IN/truncated-header.bin" \
    --no-output -- "$BIN/builddb" "$IN/truncated-header.bin" -o "$O/db.raydb"
fresh_out
timeout "$LIMIT" "$BIN/builddb" - -o "$O/db.raydb" <"$IN/truncated.bin" >"$TMP/stdout" 2>"$TMP/err"
RC=$?
why=""
((RC == 1)) || why+="exit status $RC, expected 1; "
grep -qF stdin "$TMP/err" || why+="stderr does not mention 'stdin'; "
[[ -z $(ls -A "$O") ]] || why+="left files behind: $(ls -A "$O" | tr '\n' ' '); "
result "bad input: builddb on a truncated sample file from stdin" "$why"
expect "bad input: builddb on a file with the wrong magic" 1 --err "$IN/badmagic.bin" --err magic \
    --no-output -- "$BIN/builddb" "$IN/badmagic.bin" -o "$O/db.raydb"
expect "bad input: builddb on a ray database" 1 --err "$IN/db16.raydb" --no-output -- \
    "$BIN/builddb" "$IN/db16.raydb" -o "$O/db.raydb"
expect "bad input: builddb on a nonexistent file" 1 --err "$IN/no-such.bin" --no-output -- \
    "$BIN/builddb" "$IN/no-such.bin" -o "$O/db.raydb"
expect "bad input: builddb on a directory" 1 --err "$IN" --no-output -- \
    "$BIN/builddb" "$IN" -o "$O/db.raydb"

# ---------------------------------------------------------------- bad inputs: reconstruct
expect "bad input: reconstruct with receivers of another resolution" 1 \
    --err "$IN/db16.raydb" --err "$IN/r24x16.exr" --err 16x16 --err 24x16 --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/r24x16.exr" -o "$O/v.exr"
expect "bad input: reconstruct with a database for another light" 1 \
    --err "$IN/dblight.raydb" --err "$IN/r16.exr" --err light --no-output -- \
    "$BIN/reconstruct" "$IN/dblight.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr"
expect "bad input: reconstruct on a nonexistent database" 1 --err "$IN/no-such.raydb" --no-output -- \
    "$BIN/reconstruct" "$IN/no-such.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr"
expect "bad input: reconstruct on a sample file as database" 1 --err "$IN/s16.bin" --err magic \
    --no-output -- "$BIN/reconstruct" "$IN/s16.bin" --receivers "$IN/r16.exr" -o "$O/v.exr"
expect "bad input: reconstruct on a truncated database" 1 --err "$IN/truncated.raydb" --no-output -- \
    "$BIN/reconstruct" "$IN/truncated.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr"
expect "bad input: reconstruct on a format 1.0 database" 1 --err tests/data/tiny-v1.raydb \
    --err "format 1.0 (with the grid index that 2.0 dropped)" --err "rebuild it with builddb" --no-output -- \
    "$BIN/reconstruct" tests/data/tiny-v1.raydb --receivers "$IN/r16.exr" -o "$O/v.exr"
expect "bad input: reconstruct with a non-EXR receivers file" 1 --err "$IN/s16.bin" --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/s16.bin" -o "$O/v.exr"
expect "bad input: reconstruct with a V image as receivers" 1 --err "$IN/v16.exr" --no-output -- \
    "$BIN/reconstruct" "$IN/db16.raydb" --receivers "$IN/v16.exr" -o "$O/v.exr"

# ---------------------------------------------------------------- bad inputs: slf-check
expect "bad input: slf-check on a nonexistent sample file" 1 --err "$IN/no-such.slfs" --no-output -- \
    "$BIN/slf-check" "$IN/no-such.slfs" "$IN/r16.exr"
expect "bad input: slf-check with a V image as receivers" 1 --err "$IN/v16.exr" --no-output -- \
    "$BIN/slf-check" "$IN/s16.bin" "$IN/v16.exr"
expect "bad input: slf-check with receivers of another size" 1 --err "is for a" --no-output -- \
    "$BIN/slf-check" "$IN/s16.bin" "$IN/r24x16.exr"

# ---------------------------------------------------------------- bad inputs: image tools
expect "bad input: slf-png on a nonexistent file" 1 --err "$IN/no-such.exr" --no-output -- \
    "$BIN/slf-png" "$IN/no-such.exr" "$O/v.png"
expect "bad input: slf-png on a non-EXR file" 1 --err "$IN/s16.bin" --no-output -- \
    "$BIN/slf-png" "$IN/s16.bin" "$O/v.png"
expect "bad input: slf-png with a missing channel" 1 --err "$IN/v16.exr" --err NoSuchChannel --no-output -- \
    "$BIN/slf-png" "$IN/v16.exr" "$O/v.png" --channel NoSuchChannel
expect "bad input: slf-compare on a nonexistent file" 1 --err "$IN/no-such.exr" --no-output -- \
    "$BIN/slf-compare" "$IN/no-such.exr" "$IN/v16.exr"
expect "bad input: slf-compare with images of different sizes" 1 --err 16x16 --err 24x16 --no-output -- \
    "$BIN/slf-compare" "$IN/r16.exr" "$IN/r24x16.exr" --channel A
expect "slf-compare: an image against itself" 0 --out "rmse 0.00000" --no-output -- \
    "$BIN/slf-compare" "$IN/v16.exr" "$IN/v16.exr"

# ---------------------------------------------------------------- pipes
fresh_out
PR=$O/r.exr
: >"$TMP/err"
timeout "$LIMIT" "$BIN/sample" "$SCENE" -q --resolution 32x32 --spp 1 --receivers "$PR" --samples - \
    2>>"$TMP/err" | timeout "$LIMIT" "$BIN/builddb" -q - -o "$O/db.raydb" 2>>"$TMP/err"
st=("${PIPESTATUS[@]}")
why=""
((st[0] == 0)) || why+="sample exit status ${st[0]}; "
((st[1] == 0)) || why+="builddb exit status ${st[1]}; "
[[ $(magic "$O/db.raydb" 8) == "$RAYDB_MAGIC" ]] || why+="$O/db.raydb is not a ray database; "
[[ -z $(leftover_tmp "$O") ]] || why+="temporary files left: $(leftover_tmp "$O"); "
result "pipe: sample --samples - | builddb - -o DB" "$why"

timeout "$LIMIT" "$BIN/reconstruct" -q "$O/db.raydb" --receivers "$PR" -o - >"$O/out.exr" 2>"$TMP/err"
RC=$?
why=""
((RC == 0)) || why+="exit status $RC; "
[[ $(magic "$O/out.exr" 4) == "$EXR_MAGIC" ]] || why+="stdout does not start with 76 2f 31 01 (got $(magic "$O/out.exr" 4)); "
[[ -z $(leftover_tmp "$O") ]] || why+="temporary files left: $(leftover_tmp "$O"); "
result "pipe: reconstruct -o - writes an OpenEXR to stdout" "$why"

run "$BIN/slf-png" "$O/out.exr" "$O/out.png"
why=""
((RC == 0)) || why+="slf-png exit status $RC; "
[[ $(magic "$O/out.png" 8) == "$PNG_MAGIC" ]] || why+="$O/out.png is not a PNG; "
result "pipe: the EXR from stdout is readable (slf-png)" "$why"

timeout "$LIMIT" "$BIN/reconstruct" -q - --receivers "$PR" -o "$O/out-stdin.exr" <"$O/db.raydb" 2>"$TMP/err"
RC=$?
why=""
((RC == 0)) || why+="exit status $RC; "
cmp -s "$O/out.exr" "$O/out-stdin.exr" || why+="output differs from the run with the database as a file; "
result "pipe: reconstruct reads the database from stdin" "$why"

# The same run through files gives the same bytes as through pipes.
: >"$TMP/err"
timeout "$LIMIT" "$BIN/sample" "$SCENE" -q --resolution 32x32 --spp 1 --receivers "$O/r-file.exr" \
    --samples "$O/s-file.bin" 2>>"$TMP/err" &&
    timeout "$LIMIT" "$BIN/builddb" -q "$O/s-file.bin" -o "$O/db-file.raydb" 2>>"$TMP/err" &&
    timeout "$LIMIT" "$BIN/reconstruct" -q "$O/db-file.raydb" --receivers "$O/r-file.exr" \
        -o "$O/out-file.exr" 2>>"$TMP/err"
RC=$?
why=""
((RC == 0)) || why+="a stage failed (exit status $RC); "
cmp -s "$O/db.raydb" "$O/db-file.raydb" || why+="databases differ; "
cmp -s "$O/out.exr" "$O/out-file.exr" || why+="reconstructions differ; "
result "pipe: piped and file pipelines give identical bytes" "$why"

# ---------------------------------------------------------------- signals
# SIGTERM while tracing: no output file, no temporary file.
fresh_out
"$BIN/sample" "$SCENE" -q --resolution 512x512 --mc 1024 --receivers "$O/r.exr" -o "$O/v.exr" \
    </dev/null >/dev/null 2>"$TMP/err" &
BGPID=$!
sleep 0.5
kill -TERM "$BGPID" 2>/dev/null
wait "$BGPID"
RC=$?
BGPID=""
why=""
((RC == 143)) || why+="exit status $RC, expected 143 (killed by SIGTERM: was it still running after 0.5 s?); "
[[ ! -e $O/v.exr ]] || why+="$O/v.exr exists; "
[[ -z $(leftover_tmp "$O") ]] || why+="temporary files left: $(leftover_tmp "$O"); "
result "signal: SIGTERM to sample --mc after 0.5 s leaves no output" "$why"

# SIGTERM while the output is being written: the temporary file is removed.
fresh_out
"$BIN/sample" "$SCENE" -q --resolution 512x512 --spp 8 --receivers "$O/r.exr" --samples "$O/s.bin" \
    </dev/null >/dev/null 2>"$TMP/err" &
BGPID=$!
caught=""
deadline=$((SECONDS + LIMIT))
while kill -0 "$BGPID" 2>/dev/null && ((SECONDS < deadline)); do
    caught=$(find "$O" -maxdepth 1 -name '.s.bin.tmp.*' -printf '%f' 2>/dev/null)
    [[ -n $caught ]] && break
    sleep 0.01
done
if [[ -n $caught ]]; then
    kill -TERM "$BGPID" 2>/dev/null
    wait "$BGPID"
    RC=$?
    BGPID=""
    why=""
    ((RC == 143)) || why+="exit status $RC, expected 143; "
    [[ ! -e $O/s.bin ]] || why+="$O/s.bin exists; "
    [[ -z $(leftover_tmp "$O") ]] || why+="temporary files left: $(leftover_tmp "$O"); "
    result "signal: SIGTERM to sample while writing removes its temporary file" "$why"
else
    wait "$BGPID"
    BGPID=""
    echo "SKIP signal: SIGTERM to sample while writing (the temporary file was never seen)"
fi

# ---------------------------------------------------------------- write errors
# A full disk (here: a file-size limit, with SIGXFSZ ignored so write() fails
# with EFBIG) is reported with the file's name; nothing is left behind.
fresh_out
"$BIN/sample" "$SCENE" -q --resolution 64x64 --spp 4 --receivers "$TMP/wr.exr" --samples "$TMP/ws.bin" 2>/dev/null
(
    trap '' XFSZ
    ulimit -f 16
    exec "$BIN/builddb" "$TMP/ws.bin" -o "$O/db.raydb" -q
) 2>"$TMP/err"
RC=$?
why=""
((RC == 1)) || why+="exit status $RC, expected 1; "
grep -q "db.raydb" "$TMP/err" || why+="message does not name the output: $(cat "$TMP/err"); "
grep -qi "write failed\|File too large" "$TMP/err" || why+="message does not say the write failed; "
[[ -z $(ls -A "$O") ]] || why+="left files behind: $(ls -A "$O" | tr '\n' ' '); "
result "write error: builddb on a full disk fails cleanly" "$why"

fresh_out
(
    trap '' XFSZ
    ulimit -f 16
    exec "$BIN/sample" "$SCENE" -q --resolution 64x64 --mc 4 --receivers "$O/r.exr" -o "$O/v.exr"
) 2>"$TMP/err"
RC=$?
why=""
((RC == 1)) || why+="exit status $RC, expected 1; "
grep -qi "write failed\|File too large" "$TMP/err" || why+="message does not say the write failed: $(cat "$TMP/err"); "
[[ -z $(ls -A "$O") ]] || why+="left files behind: $(ls -A "$O" | tr '\n' ' '); "
result "write error: sample on a full disk leaves neither output" "$why"

# ---------------------------------------------------------------- slf.method
# The output records every parameter that changes the image: each option
# below gives another slf.method than the defaults. (The header's string
# attributes are stored as plain bytes.)
method() { tr -c '[:print:]' '\n' <"$1" | grep -m1 -E '^(sheared|axis-aligned) filter'; }
fresh_out
"$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/default.exr" 2>"$TMP/err"
default_method=$(method "$O/default.exr")
why=""
[[ $default_method == *"bandlimit "*"(auto)"* ]] || why+="defaults: no automatic bandlimit in '$default_method'; "
# Depth layers from the indexed rays per pixel (this tiny image's median
# pixel is in the near field: 9 of them, 5 layers), 5 from 6.
[[ $default_method == *"depth layers "[1-8]" (auto)"* ]] || why+="defaults: no automatic depth layers in '$default_method'; "
"$BIN/sample" "$SCENE" -q --resolution 16x16 --spp 16 --receivers "$TMP/r16x16.exr" --samples "$TMP/s16x16.bin" &&
    "$BIN/builddb" -q "$TMP/s16x16.bin" -o "$TMP/db16x16.raydb" &&
    "$BIN/reconstruct" -q "$TMP/db16x16.raydb" --receivers "$TMP/r16x16.exr" -o "$O/v16.exr" 2>"$TMP/err" ||
    why+="16 spp: a stage failed; "
[[ $(method "$O/v16.exr") == *"depth layers 5 (auto)"* ]] || why+="16 spp: not 5 automatic depth layers; "
for opt in "--bandlimit 3" "--blend 1.5" "--max-radius 8" "--own-depth-spread 0" "--bounds global" "--light-strata 6" \
    "--cell-samples 2" "--layer-cell-samples 1" "--max-candidates 100" "--min-samples 8" "--tile 4" "--depth-layers 1" \
    "--layer-gap 0.5" "--estimator gather" "--detect-radius 4" "--detect-threshold 0.2" \
    "--lattice 0" "--lattice-tolerance 0.01" "--filter axis-aligned"; do
    # shellcheck disable=SC2086
    "$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" $opt 2>"$TMP/err" ||
        { why+="$opt: exit $?; "; continue; }
    m=$(method "$O/v.exr")
    [[ -n $m && $m != "$default_method" ]] || why+="$opt leaves slf.method '$m'; "
done
for opt in "--threads 1" "--no-pair-checks"; do
    # shellcheck disable=SC2086
    "$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" $opt 2>"$TMP/err"
    [[ $(method "$O/v.exr") == "$default_method" ]] || why+="$opt changes slf.method; "
done
"$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/aa.exr" --filter axis-aligned 2>"$TMP/err"
aa_method=$(method "$O/aa.exr")
[[ $aa_method == "axis-aligned filter"*"mu 1 (auto)"* ]] || why+="axis-aligned: no automatic mu in '$aa_method'; "
for opt in "--aa-mu 2" "--aa-max-rays 9" "--aa-max-radius 4"; do
    # shellcheck disable=SC2086
    "$BIN/reconstruct" -q "$IN/db16.raydb" --receivers "$IN/r16.exr" -o "$O/v.exr" --filter axis-aligned $opt \
        2>"$TMP/err" || { why+="$opt: exit $?; "; continue; }
    m=$(method "$O/v.exr")
    [[ -n $m && $m != "$aa_method" ]] || why+="$opt leaves slf.method '$m'; "
done
result "slf.method: every option that changes the image is recorded" "$why"

# ---------------------------------------------------------------- summary
echo
echo "cli_test: $PASSED passed, $FAILED failed"
if ((FAILED)); then
    printf '  failed: %s\n' "${FAILED_NAMES[@]}"
    exit 1
fi
exit 0
