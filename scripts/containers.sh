#!/usr/bin/env bash
# Container set-up, without any image registry: Debian's docker.io, a dockerd started here when none
# runs, a base image made by debootstrap, a wheelhouse built on the host, and the three images.
#
#   bash scripts/containers.sh prepare   every step below, in order (scripts/test.sh runs this)
#   bash scripts/containers.sh STEP      one step: install | daemon | base | wheels | images
#   bash scripts/containers.sh up        fly the compose stack (docker/compose.yaml) on the built images
#   bash scripts/containers.sh report    print how long the set-up and tests/test_containers.py took
#
# Each step prints what it did and its wall time. `prepare` writes build/containers/prepare.json,
# which tests/test_containers.py reads: docker cannot start here -> {"available": false, "reason"}
# (the tests skip with that reason; exit 0); a later step fails -> {"available": true,
# "failed_step", "reason"} (the tests fail naming the step; exit 1). Cached between runs: the base
# rootfs tarball in ~/.cache/icsrl-mav/ (ICSRL_CACHE), the wheelhouse in docker/wheels/, docker's layers.
set -euo pipefail
cd "$(dirname "$0")/.."

CACHE=${ICSRL_CACHE:-$HOME/.cache/icsrl-mav}
STATE=${ICSRL_CONTAINERS_STATE:-build/containers}
SUITE=bookworm
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
BASE_IMAGE=icsrl-mav/base:$SUITE
BASE_TARBALL=$CACHE/base-$SUITE.tar.gz
VEHICLE_IMAGE=icsrl-mav/vehicle:local
POLICY_IMAGE=icsrl-mav/policy:local
BROKER_IMAGE=icsrl-mav/broker:local
OFFLINE_PIP="--no-index --find-links /wheels"
DAEMON_WAIT_S=60
PYTHON=${PYTHON:-python3}
mkdir -p "$STATE"

say() { echo "containers: $*"; }
# A failed step: its reason goes to stderr and to $STATE/reason for prepare.json.
fail() {
  echo "containers: $*" >&2
  echo "$*" >"$STATE/reason"
  return 1
}
as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; elif sudo -n true 2>/dev/null; then sudo "$@"; else return 1; fi; }
docker_up() { docker info >/dev/null 2>&1; }
compose() {
  if docker compose version >/dev/null 2>&1; then docker compose "$@"; else docker-compose "$@"; fi
}

step_install() {
  local missing=()
  command -v dockerd >/dev/null || missing+=(docker.io)
  command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 || missing+=(docker-compose)
  command -v debootstrap >/dev/null || missing+=(debootstrap)
  if [ ${#missing[@]} -eq 0 ]; then
    say "install: docker, compose and debootstrap are here"
    return 0
  fi
  say "install: apt-get install ${missing[*]}"
  local apt=(env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}")
  if ! as_root "${apt[@]}" >"$STATE/apt.log" 2>&1; then
    as_root apt-get update -q >>"$STATE/apt.log" 2>&1 || true
    as_root "${apt[@]}" >>"$STATE/apt.log" 2>&1 ||
      fail "install: apt-get install ${missing[*]} failed (not root, or no Debian mirror): $(tail -n 2 "$STATE/apt.log" | tr '\n' ' ')" ||
      return 1
  fi
}

# Start dockerd in the background, detached from this script; wait until it answers.
start_dockerd() {
  local log=$STATE/dockerd.log
  echo "--- dockerd $* ($(date -u +%FT%TZ))" >>"$log"
  setsid dockerd "$@" >>"$log" 2>&1 </dev/null 9>&- & # 9>&-: not holding prepare's lock
  local pid=$!
  echo "$pid" >"$STATE/dockerd.pid"
  for _ in $(seq $((DAEMON_WAIT_S * 2))); do
    docker_up && return 0
    kill -0 "$pid" 2>/dev/null || return 1
    sleep 0.5
  done
  kill "$pid" 2>/dev/null || true
  return 1
}

# A daemon that has a default bridge network but no docker0 interface (seen here after another
# dockerd came and went) answers, yet cannot start a container on that network.
bridge_gone() {
  command -v ip >/dev/null && docker network inspect bridge >/dev/null 2>&1 && ! ip link show docker0 >/dev/null 2>&1
}

step_daemon() {
  if docker_up && ! bridge_gone; then
    say "daemon: dockerd answers ($(docker info --format '{{.ServerVersion}}, storage {{.Driver}}'))"
    return 0
  fi
  if docker_up; then
    [ "$(id -u)" -eq 0 ] || fail "daemon: dockerd's bridge docker0 is gone and only root may restart it" || return 1
    say "daemon: dockerd answers but its bridge docker0 is gone; restarting dockerd"
    pkill -x dockerd || true
    for _ in $(seq $((DAEMON_WAIT_S * 2))); do
      pgrep -x dockerd >/dev/null || break
      sleep 0.5
    done
    pgrep -x dockerd >/dev/null && { fail "daemon: dockerd did not stop" || return 1; }
    rm -f /var/run/docker.pid
  fi
  command -v dockerd >/dev/null || fail "daemon: no dockerd here (install docker.io)" || return 1
  if [ -S /var/run/docker.sock ] && pgrep -x dockerd >/dev/null; then
    fail "daemon: a dockerd runs but does not answer this user: $(docker info 2>&1 | tail -n 1)" || return 1
  fi
  [ "$(id -u)" -eq 0 ] || fail "daemon: no dockerd runs and only root may start one here" || return 1
  # overlay2 first; vfs where the kernel or the filesystem has no overlay; last, without iptables
  # and the default bridge (containers then use host networking only).
  local tries=("--storage-driver=overlay2" "--storage-driver=vfs"
    "--storage-driver=vfs --iptables=false --bridge=none")
  local options
  for options in "${tries[@]}"; do
    # shellcheck disable=SC2086  # options are words
    if start_dockerd $options; then
      say "daemon: started dockerd $options (pid $(cat "$STATE/dockerd.pid"), log $STATE/dockerd.log)"
      return 0
    fi
    say "daemon: dockerd $options did not come up"
  done
  fail "daemon: dockerd does not start here: $(grep -E 'level=(error|fatal)|failed to start' "$STATE/dockerd.log" | tail -n 2 | tr '\n' ' ')"
}

step_base() {
  if docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
    say "base: $BASE_IMAGE is present"
    return 0
  fi
  if [ ! -s "$BASE_TARBALL" ]; then
    command -v debootstrap >/dev/null || fail "base: no debootstrap (install it)" || return 1
    as_root true || fail "base: debootstrap needs root or passwordless sudo (or docker import a Debian" \
      "rootfs with python3 and python3-venv as $BASE_IMAGE yourself)" || return 1
    local root
    root=$(mktemp -d "${TMPDIR:-/tmp}/icsrl-base.XXXXXX")
    say "base: debootstrap --variant=minbase $SUITE (python3, python3-venv) from $MIRROR"
    if ! as_root debootstrap --variant=minbase --include=python3,python3-venv "$SUITE" "$root" "$MIRROR" \
      >"$STATE/debootstrap.log" 2>&1; then
      as_root rm -rf "$root"
      fail "base: debootstrap failed: $(tail -n 2 "$STATE/debootstrap.log" | tr '\n' ' ')" || return 1
    fi
    # What an image needs no copy of: the downloaded packages, package lists, docs, man pages, translations.
    as_root rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/usr/share/doc/* "$root"/usr/share/man/* \
      "$root"/usr/share/locale/* "$root"/var/lib/apt/lists/*
    mkdir -p "$CACHE"
    if ! as_root tar -C "$root" -czf "$BASE_TARBALL.part" .; then
      as_root rm -rf "$root" "$BASE_TARBALL.part"
      fail "base: could not write $BASE_TARBALL" || return 1
    fi
    mv "$BASE_TARBALL.part" "$BASE_TARBALL"
    as_root rm -rf "$root"
  fi
  say "base: docker import $BASE_TARBALL as $BASE_IMAGE"
  docker import --change 'CMD ["/bin/bash"]' "$BASE_TARBALL" "$BASE_IMAGE" >/dev/null ||
    fail "base: docker import $BASE_TARBALL failed" || return 1
}

step_wheels() {
  local pip=.venv/bin/pip requirements stamp=docker/wheels/.requirements
  [ -x "$pip" ] || fail "wheels: no $pip (run scripts/setup.sh)" || return 1
  requirements=$("$PYTHON" docker/requirements.py pyproject.toml) || fail "wheels: cannot read pyproject.toml" || return 1
  requirements+=$'\nsetuptools>=68'
  # The wheelhouse of the same requirement list is reused (delete docker/wheels/*.whl to refresh it).
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$requirements" ]; then
    say "wheels: docker/wheels/ holds this requirement list ($(find docker/wheels -name '*.whl' | wc -l) wheels)"
    return 0
  fi
  say "wheels: pip wheel the runtime requirements into docker/wheels/"
  rm -f "$stamp"
  # torch comes from this machine's pip config (a local CPU wheel), pinned in pyproject.toml.
  if ! "$pip" wheel --quiet --wheel-dir docker/wheels --find-links docker/wheels -r <(echo "$requirements") \
    >"$STATE/wheels.log" 2>&1; then
    fail "wheels: pip wheel failed: $(grep -v "^WARNING: Location 'file://" "$STATE/wheels.log" | tail -n 2 | tr '\n' ' ')" ||
      return 1
  fi
  echo "$requirements" >"$stamp"
  say "wheels: $(find docker/wheels -name '*.whl' | wc -l) wheels, $(du -sh docker/wheels | cut -f1)"
}

build() {
  local name=$1 dockerfile=$2 tag=$3
  shift 3
  # The classic builder: Debian's dockerd 20.10 with a newer client has no buildx here.
  # Host networking: a build step needs no bridge (and the broker's apt reaches the mirror).
  if ! DOCKER_BUILDKIT=0 docker build --network host -f "$dockerfile" -t "$tag" --build-arg BASE_IMAGE="$BASE_IMAGE" "$@" . \
    >"$STATE/build-$name.log" 2>&1; then
    fail "images: docker build $dockerfile failed: $(tail -n 3 "$STATE/build-$name.log" | tr '\n' ' ')" || return 1
  fi
  say "images: $tag ($(docker image inspect "$tag" --format '{{.Size}}' | awk '{printf "%.0f MB", $1 / 1e6}'))"
}

step_images() {
  build vehicle docker/vehicle.Dockerfile "$VEHICLE_IMAGE" --build-arg PIP_SOURCE="$OFFLINE_PIP" || return 1
  build policy docker/policy.Dockerfile "$POLICY_IMAGE" --build-arg PIP_SOURCE="$OFFLINE_PIP" || return 1
  build broker docker/broker.Dockerfile "$BROKER_IMAGE" || return 1
}

write_status() {
  "$PYTHON" - "$STATE/prepare.json" "$@" <<'EOF'
import json, sys
path, available, failed_step, reason, seconds = sys.argv[1:6]
status = {"available": available == "1", "failed_step": failed_step or None, "reason": reason or None}
status["seconds"] = {k: float(v) for k, v in (item.split("=") for item in seconds.split())}
status["images"] = {"vehicle": "icsrl-mav/vehicle:local", "policy": "icsrl-mav/policy:local",
                    "broker": "icsrl-mav/broker:local", "base": "icsrl-mav/base:bookworm"}
with open(path, "w") as f:
    json.dump(status, f, indent=2)
EOF
}

prepare() {
  local step start seconds="" total_start=$SECONDS available=0
  # One set-up at a time (two test runs at once share the wheelhouse, the tags and the status).
  exec 9>"$STATE/prepare.lock"
  flock -w 3600 9 || fail "prepare: another set-up holds $STATE/prepare.lock" || return 1
  rm -f "$STATE/prepare.json" "$STATE/reason" "$STATE/tests.json"
  for step in install daemon base wheels images; do
    start=$(date +%s.%N)
    if ! "step_$step"; then
      local reason
      reason=$(cat "$STATE/reason" 2>/dev/null || echo "step $step failed")
      if [ "$step" = install ] || [ "$step" = daemon ]; then
        write_status 0 "$step" "$reason" "$seconds"
        say "docker is not available here; tests/test_containers.py will skip: $reason"
        return 0
      fi
      write_status 1 "$step" "$reason" "$seconds"
      return 1
    fi
    seconds+=" $step=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN {printf "%.1f", b - a}')"
    [ "$step" = daemon ] && available=1
  done
  write_status "$available" "" "" "$seconds"
  say "prepare: ready in $((SECONDS - total_start)) s (${seconds# })"
}

up() {
  docker_up || fail "up: dockerd does not answer (bash scripts/containers.sh prepare)" || return 1
  export ICSRL_VEHICLE_IMAGE=$VEHICLE_IMAGE ICSRL_POLICY_IMAGE=$POLICY_IMAGE ICSRL_BROKER_IMAGE=$BROKER_IMAGE
  export ICSRL_OUT=${ICSRL_OUT:-$PWD/$STATE/out}
  mkdir -p "$ICSRL_OUT" && chmod 0777 "$ICSRL_OUT"
  local rc=0
  compose -f docker/compose.yaml -p icsrl-mav up --no-build --exit-code-from policy || rc=$?
  compose -f docker/compose.yaml -p icsrl-mav down --volumes >/dev/null 2>&1 || true
  say "up: the policy container exited $rc; its logs are in $ICSRL_OUT"
  return "$rc"
}

report() {
  "$PYTHON" - "$STATE" <<'EOF'
import json, pathlib, sys
state = pathlib.Path(sys.argv[1])
for name, label in (("prepare.json", "set-up"), ("tests.json", "tests/test_containers.py")):
    path = state / name
    if not path.exists():
        print(f"containers: {label}: not run")
        continue
    data = json.loads(path.read_text())
    if name == "prepare.json" and not data["available"]:
        print(f"containers: {label}: docker unavailable ({data['reason']})")
        continue
    seconds = data.get("seconds", {})
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items())
    print(f"containers: {label}: {sum(seconds.values()):.1f} s ({parts})")
EOF
}

case "${1:-}" in
  prepare) prepare ;;
  install | daemon | base | wheels | images) "step_$1" ;;
  up) up ;;
  report) report ;;
  -h | --help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0" ;;
  *)
    echo "containers: unknown command '${1:-}' (one of prepare, install, daemon, base, wheels, images, up, report; --help)" >&2
    exit 2
    ;;
esac
