#!/usr/bin/env bash
# The project's one test command (README and CI both run it): set up, lint, run pytest.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh --runslow` for the full suite.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# The container stack (tests/test_containers.py): docker, a base image, the wheelhouse, the images.
# It never stops the run: where docker cannot start those tests skip; a failed step fails them.
bash scripts/containers.sh prepare || echo "test: container set-up failed (tests/test_containers.py names the step)" >&2
export ICSRL_CONTAINERS_PREPARED=1
status=0
.venv/bin/python -m pytest "$@" || status=$?
bash scripts/containers.sh report || true
if [ "$status" -eq 5 ]; then
  echo "test: pytest collected no tests" >&2
  exit 1
fi
exit "$status"
