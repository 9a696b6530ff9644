#!/usr/bin/env bash
# Gradescope runs this once, when it builds the autograder's image (as root, in $AUTOGRADER_ROOT/source).
# It installs Python 3 where the image has none, then THIS kit's gi-oracle from the wheel inside the
# kit (gi-oracle is not on PyPI), with its dependencies from PyPI, into a virtual environment of its own.
# The venv is root's alone (0700): the student's code, run as an unprivileged user where bubblewrap cannot
# start, must read no copy of gi-oracle, JAX, Dask or hypothesis; it gets the standard library and a NumPy
# of its own ($ROOT/student-numpy, the grader's version, readable by every user).
set -euo pipefail
ROOT="${AUTOGRADER_ROOT:-/autograder}"
KIT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
WHEEL="$KIT/@WHEEL@"
if ! python3 -c 'import sys, venv, ensurepip; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
    if command -v apt-get >/dev/null; then
        apt-get update
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends python3 python3-venv python3-pip
    fi
fi
python3 -c 'import sys; sys.exit(sys.version_info < (3, 10))' || {
    echo "setup.sh: gi-oracle needs Python 3.10 or newer; this image has $(python3 -V 2>&1)" >&2; exit 1; }
python3 -m venv "$ROOT/gi-oracle-venv"
chmod 700 "$ROOT/gi-oracle-venv"
"$ROOT/gi-oracle-venv/bin/python" -m pip install --upgrade pip
"$ROOT/gi-oracle-venv/bin/python" -m pip install "$WHEEL"
NUMPY="$("$ROOT/gi-oracle-venv/bin/python" -c 'import numpy; print(numpy.__version__)')"
"$ROOT/gi-oracle-venv/bin/python" -m pip install --no-deps --target "$ROOT/student-numpy" "numpy==$NUMPY"
chmod -R a+rX "$ROOT/student-numpy"
"$ROOT/gi-oracle-venv/bin/gi-oracle" --version
