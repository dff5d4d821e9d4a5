# Helpers of the shell tests (sourced). Each sets fail=1 on a failed check.
less_than() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a < b) }'; }
is_number() { [[ $1 =~ ^-?[0-9]+(\.[0-9]*)?([eE][-+]?[0-9]+)?$ ]]; }
# check_below NAME FIGURE BOUND: FIGURE must be a number below BOUND; an
# empty or non-numeric figure (a stage that failed) is a failure.
check_below() {
    if ! is_number "$2"; then echo "FAIL $1: no figure ('$2')"; fail=1
    elif less_than "$2" "$3"; then echo "PASS $1: $2 < $3"
    else echo "FAIL $1: $2 >= $3"; fail=1; fi
}
