#!/usr/bin/env bash
# Create .venv with Python 3.11 and install the package with its test, bench and docs extras.
# The installer is uv (installed into .venv by pip) when it can be: it resolves, downloads and
# unpacks in parallel, about half of pip's time on 2 cores (bytecode compiled, as pip does);
# pip itself when uv cannot be installed or fails. Either installs the same releases.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if .venv/bin/python -m pip install --quiet uv 2>/dev/null &&
   .venv/bin/uv pip install --quiet --python .venv/bin/python --compile-bytecode -e ".[test,bench,docs]"; then
  exit 0
fi
echo "setup: installing with pip" >&2
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".[test,bench,docs]"
