#!/usr/bin/env bash
# Mutation check of the accuracy tests (issue 13): runs them against
# deliberately broken stages and shows that each mutant makes them fail. A
# mutant is a folder of wrappers given to the tests as BIN: the real tools,
# except one that crashes on one case or runs with options that break the
# method. Exit 0 only if every mutant was caught.
#
#   make test-mutants            (or: bash tests/mutants.sh [MUTANT...])
#
# Not part of `make test` (about 15 minutes); the tests it runs are.
set -uo pipefail
cd "$(dirname "$0")/.."
REAL=$(cd "${BIN:-bin}" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# The accuracy tests: each must exit non-zero under every mutant it is
# listed for.
SUITES="tests/e2e_test.sh tests/hard_cases_test.sh tests/analytic_test.sh"

# wrapper DIR TOOL BODY: DIR/TOOL runs BODY with "$@" the caller's arguments
# and $real the real tool.
wrapper() {
    mkdir -p "$1"
    for t in sample builddb reconstruct slf-compare slf-png; do
        [[ -e $1/$t ]] || ln -s "$REAL/$t" "$1/$t"
    done
    rm -f "$1/$2"
    printf '#!/usr/bin/env bash\nreal=%q\n%s\n' "$REAL/$2" "$3" >"$1/$2"
    chmod +x "$1/$2"
}
# forced OPTION VALUE...: a body that drops the caller's own values of the
# given options and appends the forced ones (CLI11 refuses an option twice).
forced() {
    local drop="" add=""
    while (($#)); do drop="$drop $1"; add="$add $1 $2"; shift 2; done
    cat <<EOF
args=()
skip=0
for a in "\$@"; do
    if ((skip)); then skip=0; continue; fi
    for d in $drop; do [[ \$a == "\$d" ]] && { skip=1; continue 2; }; done
    args+=("\$a")
done
exec "\$real" "\${args[@]}" $add
EOF
}

declare -A BODY TOOL
TOOL[crash-one-case]=reconstruct
BODY[crash-one-case]='for a in "$@"; do [[ $a == *tilted* || $a == *layers* || $a == */v4.exr ]] && exit 1; done; exec "$real" "$@"'
TOOL[global-bounds-one-stratum]=reconstruct
BODY[global-bounds-one-stratum]=$(forced --bounds global --light-strata 1)
TOOL[max-radius-2]=reconstruct
BODY[max-radius-2]=$(forced --max-radius 2)
TOOL[bandlimit-0.3]=reconstruct
BODY[bandlimit-0.3]=$(forced --bandlimit 0.3)
TOOL[one-filter-per-wedge]=reconstruct
BODY[one-filter-per-wedge]=$(forced --depth-layers 1)
TOOL[no-near-field-rays]=sample
BODY[no-near-field-rays]='for a in "$@"; do [[ $a == --mc ]] && exec "$real" "$@"; done
'$(forced --near-spp 0)

mutants=("$@")
((${#mutants[@]})) || mutants=(crash-one-case global-bounds-one-stratum max-radius-2 bandlimit-0.3 one-filter-per-wedge
    no-near-field-rays)
survived=0
for m in "${mutants[@]}"; do
    [[ -n ${TOOL[$m]:-} ]] || { echo "unknown mutant $m"; exit 2; }
    dir=$tmp/$m
    wrapper "$dir" "${TOOL[$m]}" "${BODY[$m]}"
    caught=""
    for s in $SUITES; do
        if BIN=$dir bash "$s" >"$tmp/$m.$(basename "$s").log" 2>&1; then
            :
        else
            caught="$caught $(basename "$s" .sh)"
        fi
    done
    if [[ -n $caught ]]; then
        echo "KILLED   $m (failed:$caught)"
    else
        echo "SURVIVED $m: every accuracy test passed with it"
        survived=1
    fi
done
exit $survived
