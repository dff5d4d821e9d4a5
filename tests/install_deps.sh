#!/usr/bin/env bash
# Checks that the Debian packages the build needs are installed and installs
# the missing ones (as root), or prints the command to run (otherwise).
#
#   bash tests/install_deps.sh      # also run by `make check-deps`, `make test`
#
# Exit status: 0 when everything is (now) installed; 1 when packages are
# missing and this is not root, or when apt-get fails.
# Fast when nothing is missing: one dpkg-query call, no apt.
set -euo pipefail

PACKAGES=(
    libembree-dev libopenexr-dev libcgal-dev libtbb-dev
    libtomlplusplus-dev libcli11-dev libgtest-dev libpng-dev libgmp-dev libdeflate-dev
    pkg-config g++ make python3 python3-venv clang-14 libclang-rt-14-dev
    # Mitsuba 3's LLVM JIT (the interop test, tests/install_python_deps.sh)
    libllvm19
)

# Prints the packages that are not fully installed. dpkg-query prints one
# line per known package (status abbreviation such as "ii " or "rc ") and
# complains on stderr about packages it has never heard of; the second status
# letter is 'i' only for an installed package.
missing_packages() {
    local -A installed=()
    local name status
    if command -v dpkg-query >/dev/null 2>&1; then
        while IFS=$'\t' read -r name status; do
            [[ ${status:1:1} == i ]] && installed[${name%%:*}]=1
        done < <(dpkg-query -W -f='${Package}\t${db:Status-Abbrev}\n' "${PACKAGES[@]}" 2>/dev/null || true)
    fi
    local p
    for p in "${PACKAGES[@]}"; do
        [[ -n ${installed[$p]:-} ]] || printf '%s\n' "$p"
    done
}

mapfile -t MISSING < <(missing_packages)
if ((${#MISSING[@]} == 0)); then
    exit 0
fi

echo "install_deps: missing packages: ${MISSING[*]}" >&2
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install_deps: apt-get not found; install the packages above with your package manager" >&2
    exit 1
fi
if [[ $(id -u) -ne 0 ]]; then
    echo "install_deps: not root; run:" >&2
    echo "sudo apt-get install -y ${MISSING[*]}"
    exit 1
fi

export DEBIAN_FRONTEND=noninteractive
echo "install_deps: apt-get update" >&2
apt-get update
echo "install_deps: apt-get install -y ${MISSING[*]}" >&2
apt-get install -y "${MISSING[@]}"

mapfile -t STILL < <(missing_packages)
if ((${#STILL[@]} != 0)); then
    echo "install_deps: still missing after apt-get install: ${STILL[*]}" >&2
    exit 1
fi
echo "install_deps: all build dependencies installed" >&2
