#!/usr/bin/env bash
# The project's one test command (README and CI both run it): set up, lint, run pytest.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh --runslow` for the full suite.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
status=0
.venv/bin/python -m pytest "$@" || status=$?
if [ "$status" -eq 5 ]; then
  echo "test: pytest collected no tests" >&2
  exit 1
fi
exit "$status"
