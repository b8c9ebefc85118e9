#!/usr/bin/env bash
# The project's one test command (README and CI both run it): set up, lint, prepare the containers,
# run pytest, then run the CPU-sensitive tests again with NumPy's and torch's SIMD dispatch narrowed
# and the one_world tests again on the batched code alone (ICSRL_BATCHED_ONLY=1).
# Extra arguments go to pytest, e.g. `bash scripts/test.sh --runslow` for the full suite.
# Each phase prints its wall time; the last line sums them up.
set -euo pipefail
cd "$(dirname "$0")/.."

timings=()
phase_start=$SECONDS
phase() { # phase NAME: close the running phase under NAME
  timings+=("$1 $((SECONDS - phase_start)) s")
  echo "test: $1 done in $((SECONDS - phase_start)) s"
  phase_start=$SECONDS
}

bash scripts/setup.sh
# The real autopilots' SITL builds (tests/test_autopilots.py, the autopilot container): a folder of
# bundles named by ICSRL_SITL_BUNDLES, else the one a CI machine lays beside the clone; unpacked
# into ~/.cache/icsrl-mav/sitl once (icsrl_mav/sitl.py). Without either the tests skip, saying so.
if [ -z "${ICSRL_SITL_BUNDLES:-}" ] && [ -d ../shared/sitl ]; then
  ICSRL_SITL_BUNDLES=$(cd ../shared/sitl && pwd)
  export ICSRL_SITL_BUNDLES
fi
.venv/bin/python -c 'from icsrl_mav import sitl
for find in (sitl.find_arducopter, sitl.find_px4):
    b = find()
    print("test: SITL", getattr(b, "path", None) or b.reason)'
phase set-up
.venv/bin/ruff check .
.venv/bin/ruff format --check .
phase lint
# The container stack (tests/test_containers.py): docker, a base image, the wheelhouse, the images.
# It never stops the run: where docker cannot start those tests skip; a failed step fails them.
bash scripts/containers.sh prepare || echo "test: container set-up failed (tests/test_containers.py names the step)" >&2
export ICSRL_CONTAINERS_PREPARED=1
phase containers
status=0
.venv/bin/python -m pytest "$@" || status=$?
phase pytest
if [ "$status" -eq 5 ]; then
  echo "test: pytest collected no tests" >&2
  status=1
fi

# Another CPU runs other SIMD kernels (their last bits differ). The tests marked cpu_sensitive run
# again with every dispatched NumPy feature this CPU has switched off (down to NumPy's compiled
# baseline: as far as this CPU allows) and torch on its default (non-AVX) kernels; both runs must pass.
narrow=$(.venv/bin/python -c 'from numpy._core import _multiarray_umath as m
print(" ".join(f for f in m.__cpu_dispatch__ if m.__cpu_features__.get(f)))')
if [ -n "$narrow" ]; then
  echo "test: the cpu_sensitive tests again with NPY_DISABLE_CPU_FEATURES=\"$narrow\" ATEN_CPU_CAPABILITY=default"
  narrow_status=0
  NPY_DISABLE_CPU_FEATURES="$narrow" ATEN_CPU_CAPABILITY=default .venv/bin/python -m pytest -m cpu_sensitive "$@" ||
    narrow_status=$?
  # 5: no cpu_sensitive test among the ones asked for (e.g. `bash scripts/test.sh tests/test_geo.py`)
  [ "$narrow_status" -eq 0 ] || [ "$narrow_status" -eq 5 ] || status=$narrow_status
  phase "pytest (narrowed dispatch)"
else
  echo "test: this CPU has no NumPy SIMD level above the compiled baseline; the first run was the narrowed one"
fi

# The one-world copies off (icsrl_mav/one_world.py): the tests marked one_world (the copies'
# equalities, the live decision end to end) again on the batched code alone; both runs must pass.
echo "test: the one_world tests again with ICSRL_BATCHED_ONLY=1"
batched_status=0
ICSRL_BATCHED_ONLY=1 .venv/bin/python -m pytest -m one_world "$@" || batched_status=$?
[ "$batched_status" -eq 0 ] || [ "$batched_status" -eq 5 ] || status=$batched_status
phase "pytest (batched only)"

bash scripts/containers.sh report || true
echo "test: $(IFS=,; echo "${timings[*]}" | sed 's/,/, /g'); load average $(cut -d' ' -f1-3 /proc/loadavg)"
exit "$status"
