#!/usr/bin/env bash
# Set up (if needed), lint (ruff), type-check (mypy), check the layers (lint-imports), all
# configured in pyproject.toml, build the documentation site (mkdocs.yml; --strict: a broken
# link or reference fails) and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/mypy
.venv/bin/lint-imports --no-cache --no-logo  # the layers contract (pyproject.toml, [tool.importlinter])
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --quiet  # (the variable: no Material end-of-life banner)
# two test processes (files kept together, so a module's fixtures are made once): most of the
# suite's time is compiling and starting subprocesses, which one process leaves a core idle for
.venv/bin/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder tests "$@"
