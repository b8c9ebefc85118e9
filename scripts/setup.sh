#!/usr/bin/env bash
# Set up a fresh machine: a virtual environment in .venv with the package, its pinned
# PyTorch (CPU wheel) and the development/test tools. Safe to run again. Prints one line per
# step as it starts and another with its seconds when it is done.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "setup: need Python >= 3.11 (found $("$PYTHON" --version 2>&1)); set PYTHON=python3.11" >&2
  exit 1
fi
SETUP_START=$SECONDS
# step "what" command...: say what starts, run it, say how long it took.
step() {
  local what=$1 start=$SECONDS
  shift
  echo "setup: $what ..."
  "$@"
  echo "setup: $what: done in $((SECONDS - start)) s"
}
export PIP_DISABLE_PIP_VERSION_CHECK=1
# (This machine's pip config names find-links folders that may not exist; drop those warnings.)
quiet() { "$@" 2>&1 | { grep -v "^WARNING: Location 'file://" || true; }; }
if [ -x .venv/bin/python ]; then
  echo "setup: virtual environment .venv exists"
else
  step "virtual environment .venv" "$PYTHON" -m venv .venv
fi
# torch first and pinned, so no dependency pulls a multi-GB CUDA build.
step "PyTorch 2.13.0 (CPU wheel)" quiet .venv/bin/pip install -q "torch==2.13.0"
step "the package and its development tools (pip install -e .[dev])" quiet .venv/bin/pip install -q -e ".[dev]"
# Debian packages the tests use, installed when missing (root + apt only): the MQTT tests run a
# real broker (mosquitto); PX4 SITL's start-up script computes its time-outs with bc.
missing=()
command -v mosquitto >/dev/null || missing+=(mosquitto)
command -v bc >/dev/null || missing+=(bc)
install_debian() {
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"; } >/dev/null 2>&1 \
    || echo "setup: could not install ${missing[*]} (the tests that need them will skip)" >&2
}
if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: mosquitto and bc present"
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  step "${missing[*]} (apt-get)" install_debian
else
  echo "setup: ${missing[*]} missing and not installable here (the tests that need them will skip)"
fi
echo "setup: ready in $((SECONDS - SETUP_START)) s (.venv/bin/icsrl --help)"
