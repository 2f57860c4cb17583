#!/usr/bin/env bash
# Set up (if needed), lint (ruff), type-check (mypy), check the layers (lint-imports), all
# configured in pyproject.toml, build the documentation site (mkdocs.yml; --strict: a broken
# link or reference fails) and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
# the other static checks (one process, about 20 s) run beside the tests, on the core the two
# test processes leave idle while they start and near their end; their output follows the tests'
checks_log=$(mktemp)
trap 'rm -f "$checks_log"' EXIT
(
  .venv/bin/mypy
  .venv/bin/lint-imports --no-cache --no-logo  # the layers contract (pyproject.toml, [tool.importlinter])
  NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --quiet  # (the variable: no Material end-of-life banner)
) >"$checks_log" 2>&1 &
checks=$!
# two test processes (files kept together, so a module's fixtures are made once): most of the
# suite's time is compiling and starting subprocesses, which one process leaves a core idle for
status=0
.venv/bin/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder tests "$@" || status=$?
checks_status=0
wait "$checks" || checks_status=$?
cat "$checks_log"
if [ "$checks_status" -ne 0 ]; then
  echo "scripts/test.sh: the static checks (mypy, lint-imports, mkdocs) failed" >&2
  exit "$checks_status"
fi
exit "$status"
