#!/usr/bin/env bash
# Creates the Python environment of the Python tests and the Mitsuba
# adapter: a virtual environment with the project's formats package
# (formats/python, editable), numpy, OpenEXR, pytest, matplotlib (the
# report's plots), pyoidn and flip-evaluator (the report's denoised Monte
# Carlo and FLIP); then Mitsuba 3.
#
#   bash tests/install_python_deps.sh VENV     # run by `make test`
#
# Where pip cannot install Mitsuba (no network, no wheel for this platform),
# VENV/.no-mitsuba says why and the interop test fails with that message
# (or skips with it, under SLF_SKIP_INTEROP=1). Everything else is required. Exit 0 when the
# environment is ready.
set -euo pipefail
VENV=${1:?usage: install_python_deps.sh VENV}
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if [[ ! -x $VENV/bin/python ]]; then
    echo "install_python_deps: creating $VENV" >&2
    "$PY" -m venv "$VENV"
fi
pip() { "$VENV/bin/python" -m pip --disable-pip-version-check -q "$@"; }
pip install 'numpy>=1.21' 'OpenEXR>=3.2' pytest matplotlib
# The report's peers and perceptual metric (issue 12): Intel Open Image
# Denoise on the CPU, NVIDIA's FLIP.
pip install 'pyoidn>=2.3' 'flip-evaluator>=1.6'
pip install --no-deps -e formats/python
rm -f "$VENV/.no-mitsuba"
# Mitsuba's LLVM variant compiles with the system's libLLVM; Dr.Jit 1.x
# needs LLVM 17 or newer (with 14 to 16 it aborts in instruction
# selection), and tests/install_deps.sh installs libllvm19.
if ! log=$(pip install 'mitsuba>=3.5' 2>&1); then
    printf 'pip could not install mitsuba:\n%s\n' "$log" | tail -5 >"$VENV/.no-mitsuba"
    echo "install_python_deps: $(head -1 "$VENV/.no-mitsuba")" >&2
fi
"$VENV/bin/python" -c 'import numpy, OpenEXR, matplotlib, slfformats, pyoidn, flip_evaluator'
touch "$VENV/.ready"
