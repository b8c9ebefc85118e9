#!/usr/bin/env bash
# Set up a fresh machine: a virtual environment in .venv with the package, its pinned
# PyTorch (CPU wheel) and the development/test tools. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "setup: need Python >= 3.11 (found $("$PYTHON" --version 2>&1)); set PYTHON=python3.11" >&2
  exit 1
fi
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
export PIP_DISABLE_PIP_VERSION_CHECK=1
# torch first and pinned, so no dependency pulls a multi-GB CUDA build.
# (This machine's pip config names find-links folders that may not exist; drop those warnings.)
quiet() { "$@" 2>&1 | { grep -v "^WARNING: Location 'file://" || true; }; }
quiet .venv/bin/pip install -q "torch==2.13.0"
quiet .venv/bin/pip install -q -e ".[dev]"
# The MQTT tests run a real broker: Debian's mosquitto, installed when missing (root + apt only).
if ! command -v mosquitto >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto; } >/dev/null 2>&1 \
    || echo "setup: could not install mosquitto (the MQTT tests will skip)" >&2
fi
echo "setup: ready (.venv/bin/icsrl --help)"
