#!/usr/bin/env bash
# Set up (if needed), lint (ruff, configured in pyproject.toml) and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
# two test processes (files kept together, so a module's fixtures are made once): most of the
# suite's time is compiling and starting subprocesses, which one process leaves a core idle for
.venv/bin/python -m pytest -q -n 2 --dist loadfile tests "$@"
