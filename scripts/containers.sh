#!/usr/bin/env bash
# Container set-up, without any image registry: Debian's docker.io, a dockerd started here when none
# runs, a base image made by debootstrap, a wheelhouse built on the host, the three images, and the
# ArduCopter SITL image where a build of it is found.
#
#   bash scripts/containers.sh prepare   every step below, in order (scripts/test.sh runs this)
#   bash scripts/containers.sh STEP      one step: install | daemon | base | wheels | images | arducopter
#   bash scripts/containers.sh up        fly the compose stack (docker/compose.yaml) on the built images
#   bash scripts/containers.sh up arducopter   the same against ArduCopter SITL (docker/compose.arducopter.yaml)
#   bash scripts/containers.sh report    print how long the set-up and tests/test_containers.py took
#
# Each step prints what it did and its wall time. `prepare` writes build/containers/prepare.json,
# which tests/test_containers.py reads: docker cannot start here -> {"available": false, "reason"}
# (the tests skip with that reason; exit 0); a later step fails -> {"available": true,
# "failed_step", "reason"} (the tests fail naming the step; exit 1). No ArduCopter SITL build here
# (sitl.find_arducopter: ICSRL_ARDUCOPTER_SITL, or the bundle in ICSRL_SITL_BUNDLES) -> no
# arducopter image and {"arducopter_missing": reason} (its tests skip with it). Cached between
# runs: the base rootfs tarball and the wheelhouse in ~/.cache/icsrl-mav/ (ICSRL_CACHE), docker's layers.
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
ARDUCOPTER_IMAGE=icsrl-mav/arducopter:local
# The arducopter image's build context: the binary and copter.parm, copied here (git-ignored build/).
ARDUCOPTER_CONTEXT=build/arducopter-sitl
# The wheelhouse: outside the build context (the images never copy it), served to the builds over
# loopback HTTP on this port (another free one if it is taken; the port is part of the dependency
# layers' cache key, so a fixed one keeps them cached from run to run). Below Linux's ephemeral
# range (32768-60999), so no outgoing connection of another program holds it for a moment.
WHEELS=${ICSRL_WHEELS:-$CACHE/wheels}
WHEELS_PORT=${ICSRL_WHEELS_PORT:-28517}
WHEELS_SERVER_PID=""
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
  local pip=.venv/bin/pip requirements stamp=$WHEELS/.requirements
  [ -x "$pip" ] || fail "wheels: no $pip (run scripts/setup.sh)" || return 1
  requirements=$("$PYTHON" docker/requirements.py pyproject.toml) || fail "wheels: cannot read pyproject.toml" || return 1
  requirements+=$'\nsetuptools>=68'
  # An older set-up kept the wheelhouse in docker/wheels/, inside every build context: moved, not rebuilt.
  if [ ! -e "$WHEELS" ] && [ -f docker/wheels/.requirements ]; then
    say "wheels: moving docker/wheels/*.whl (out of the build context) to $WHEELS"
    mkdir -p "$WHEELS"
    mv docker/wheels/*.whl docker/wheels/.requirements "$WHEELS"/
  fi
  # The wheelhouse of the same requirement list is reused (delete $WHEELS to refresh it).
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$requirements" ]; then
    say "wheels: $WHEELS holds this requirement list ($(find "$WHEELS" -name '*.whl' | wc -l) wheels)"
    return 0
  fi
  say "wheels: pip wheel the runtime requirements into $WHEELS"
  mkdir -p "$WHEELS"
  rm -f "$stamp"
  # torch comes from this machine's pip config (a local CPU wheel), pinned in pyproject.toml.
  if ! "$pip" wheel --quiet --wheel-dir "$WHEELS" --find-links "$WHEELS" -r <(echo "$requirements") \
    >"$STATE/wheels.log" 2>&1; then
    fail "wheels: pip wheel failed: $(grep -v "^WARNING: Location 'file://" "$STATE/wheels.log" | tail -n 2 | tr '\n' ' ')" ||
      return 1
  fi
  echo "$requirements" >"$stamp"
  say "wheels: $(find "$WHEELS" -name '*.whl' | wc -l) wheels, $(du -sh "$WHEELS" | cut -f1)"
}

# A static HTTP server of $WHEELS on 127.0.0.1 for the builds (pip --find-links); it ends with this
# script (stop_wheels_server, on exit and on INT/TERM) or, killed with it, when its parent is gone.
WHEELS_SERVER='
import functools, http.server, os, pathlib, sys, threading, time
folder, port, portfile = sys.argv[1], int(sys.argv[2]), pathlib.Path(sys.argv[3])
handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=folder)
try:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
except OSError:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
parent = os.getppid()
def orphaned():
    while os.getppid() == parent:
        time.sleep(1)
    os._exit(0)
threading.Thread(target=orphaned, daemon=True).start()
portfile.write_text(str(server.server_address[1]))
server.serve_forever()
'

start_wheels_server() {
  local portfile=$STATE/wheels.port
  rm -f "$portfile"
  "$PYTHON" -c "$WHEELS_SERVER" "$WHEELS" "$WHEELS_PORT" "$portfile" >"$STATE/wheels-server.log" 2>&1 </dev/null 9>&- &
  WHEELS_SERVER_PID=$!
  trap stop_wheels_server EXIT
  trap 'exit 130' INT
  trap 'exit 143' TERM
  for _ in $(seq 40); do
    [ -s "$portfile" ] && break
    kill -0 "$WHEELS_SERVER_PID" 2>/dev/null || break
    sleep 0.25
  done
  [ -s "$portfile" ] || fail "images: the wheelhouse server did not start: $(tail -n 2 "$STATE/wheels-server.log" | tr '\n' ' ')" ||
    return 1
  WHEELS_URL=http://127.0.0.1:$(cat "$portfile")/
  [ "$(cat "$portfile")" = "$WHEELS_PORT" ] ||
    say "images: port $WHEELS_PORT is taken, the wheelhouse is served on $WHEELS_URL (dependency layers rebuilt)"
}

stop_wheels_server() {
  [ -n "$WHEELS_SERVER_PID" ] || return 0
  kill "$WHEELS_SERVER_PID" 2>/dev/null || true
  wait "$WHEELS_SERVER_PID" 2>/dev/null || true
  WHEELS_SERVER_PID=""
}

# build NAME DOCKERFILE TAG [--build-arg ...]: from the repo root, or from $CONTEXT if set.
build() {
  local name=$1 dockerfile=$2 tag=$3 context=${CONTEXT:-.} start
  shift 3
  start=$(date +%s.%N)
  # The classic builder: Debian's dockerd 20.10 with a newer client has no buildx.
  # Host networking: the build reaches the wheelhouse on the host's loopback (and the broker's apt the mirror).
  if ! DOCKER_BUILDKIT=0 docker build --network host -f "$dockerfile" -t "$tag" --build-arg BASE_IMAGE="$BASE_IMAGE" "$@" "$context" \
    >"$STATE/build-$name.log" 2>&1; then
    fail "images: docker build $dockerfile failed: $(tail -n 3 "$STATE/build-$name.log" | tr '\n' ' ')" || return 1
  fi
  local seconds megabytes
  seconds=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN {printf "%.1f", b - a}')
  megabytes=$(docker image inspect "$tag" --format '{{.Size}}' | awk '{printf "%.0f", $1 / 1e6}')
  echo "$name $seconds $megabytes" >>"$STATE/images.txt"
  say "images: $tag ($megabytes MB, built in $seconds s)"
}

step_images() {
  [ -s "$WHEELS/.requirements" ] || fail "images: no wheelhouse in $WHEELS (bash scripts/containers.sh wheels)" || return 1
  rm -f "$STATE/images.txt"
  start_wheels_server || return 1
  # The wheelhouse's digest: a cache key of the dependency layers (WHEELHOUSE in the Dockerfiles).
  local digest rc=0
  digest=$(find "$WHEELS" -maxdepth 1 -name '*.whl' -printf '%f %s\n' | sort | sha256sum | cut -c1-16)
  local offline=(--build-arg PIP_SOURCE="--no-index --find-links $WHEELS_URL" --build-arg WHEELHOUSE="$digest")
  build vehicle docker/vehicle.Dockerfile "$VEHICLE_IMAGE" "${offline[@]}" &&
    build policy docker/policy.Dockerfile "$POLICY_IMAGE" "${offline[@]}" || rc=1
  stop_wheels_server
  [ "$rc" -eq 0 ] || return 1
  build broker docker/broker.Dockerfile "$BROKER_IMAGE" || return 1
}

# ArduCopter SITL: the build icsrl_mav/sitl.py finds (ICSRL_ARDUCOPTER_SITL, or the bundle in
# ICSRL_SITL_BUNDLES, unpacked once into its cache), its binary and copter.parm copied into
# $ARDUCOPTER_CONTEXT, the image built from there. None found: no image, the reason in
# $STATE/arducopter.missing (prepare.json's arducopter_missing; the tests skip with it).
step_arducopter() {
  rm -f "$STATE/arducopter.missing"
  local found
  found=$("$PYTHON" -c '
from icsrl_mav import sitl
build = sitl.find_arducopter()
if isinstance(build, sitl.Missing):
    print("missing", build.reason, sep="\t")
else:
    print("build", build.path, build.defaults, build.source, sep="\t")
' 2>"$STATE/arducopter-find.log") ||
    fail "arducopter: looking for the ArduCopter SITL build failed: $(tail -n 2 "$STATE/arducopter-find.log" | tr '\n' ' ')" ||
    return 1
  local kind binary defaults source
  IFS=$'\t' read -r kind binary defaults source <<<"$found"
  if [ "$kind" = missing ]; then
    echo "$binary" >"$STATE/arducopter.missing"
    say "arducopter: no image: $binary"
    return 0
  fi
  rm -rf "$ARDUCOPTER_CONTEXT"
  mkdir -p "$ARDUCOPTER_CONTEXT"
  install -m 0755 "$binary" "$ARDUCOPTER_CONTEXT/arducopter" &&
    install -m 0644 "$defaults" "$ARDUCOPTER_CONTEXT/copter.parm" ||
    fail "arducopter: cannot copy $binary and $defaults into $ARDUCOPTER_CONTEXT" || return 1
  say "arducopter: $binary ($source) and its copter.parm copied into $ARDUCOPTER_CONTEXT"
  CONTEXT=$ARDUCOPTER_CONTEXT build arducopter docker/arducopter.Dockerfile "$ARDUCOPTER_IMAGE" || return 1
}

write_status() {
  "$PYTHON" - "$STATE/prepare.json" "$@" <<'EOF'
import json, pathlib, sys
path, available, failed_step, reason, seconds = sys.argv[1:6]
status = {"available": available == "1", "failed_step": failed_step or None, "reason": reason or None}
status["seconds"] = {k: float(v) for k, v in (item.split("=") for item in seconds.split())}
status["images"] = {"vehicle": "icsrl-mav/vehicle:local", "policy": "icsrl-mav/policy:local",
                    "broker": "icsrl-mav/broker:local", "base": "icsrl-mav/base:bookworm",
                    "arducopter": "icsrl-mav/arducopter:local"}
# no ArduCopter SITL build found: no arducopter image, and why (the step arducopter)
missing = pathlib.Path(path).with_name("arducopter.missing")
status["arducopter_missing"] = missing.read_text().strip() if missing.exists() else None
if status["arducopter_missing"]:
    status["images"]["arducopter"] = None
# each image's build: wall seconds and size (scripts/containers.sh build)
builds = pathlib.Path(path).with_name("images.txt")
if builds.exists():
    status["builds"] = {name: {"seconds": float(s), "megabytes": int(mb)}
                        for name, s, mb in (line.split() for line in builds.read_text().splitlines())}
with open(path, "w") as f:
    json.dump(status, f, indent=2)
EOF
}

prepare() {
  local step start seconds="" total_start=$SECONDS available=0
  # One set-up at a time (two test runs at once share the wheelhouse, the tags and the status).
  exec 9>"$STATE/prepare.lock"
  flock -w 3600 9 || fail "prepare: another set-up holds $STATE/prepare.lock" || return 1
  rm -f "$STATE/prepare.json" "$STATE/reason" "$STATE/tests.json" "$STATE/images.txt" "$STATE/arducopter.missing"
  for step in install daemon base wheels images arducopter; do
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

# up [arducopter]: the stack on sim_vehicle (docker/compose.yaml), or on ArduCopter SITL.
up() {
  docker_up || fail "up: dockerd does not answer (bash scripts/containers.sh prepare)" || return 1
  export ICSRL_VEHICLE_IMAGE=$VEHICLE_IMAGE ICSRL_POLICY_IMAGE=$POLICY_IMAGE ICSRL_BROKER_IMAGE=$BROKER_IMAGE
  export ICSRL_ARDUCOPTER_IMAGE=$ARDUCOPTER_IMAGE
  export ICSRL_OUT=${ICSRL_OUT:-$PWD/$STATE/out}
  local file=docker/compose.yaml project=icsrl-mav
  case "${1:-}" in
    "") ;;
    arducopter)
      file=docker/compose.arducopter.yaml project=icsrl-ardu
      docker image inspect "$ARDUCOPTER_IMAGE" >/dev/null 2>&1 ||
        fail "up: no $ARDUCOPTER_IMAGE (bash scripts/containers.sh arducopter, with ICSRL_SITL_BUNDLES or ICSRL_ARDUCOPTER_SITL set)" ||
        return 1
      ;;
    *) fail "up: unknown stack '$1' (none for sim_vehicle, or arducopter)" || return 1 ;;
  esac
  mkdir -p "$ICSRL_OUT" && chmod 0777 "$ICSRL_OUT"
  local rc=0
  compose -f "$file" -p "$project" up --no-build --exit-code-from policy || rc=$?
  compose -f "$file" -p "$project" down --volumes >/dev/null 2>&1 || true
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
    builds = data.get("builds", {})
    if builds:
        parts = ", ".join(f"{k} {v['seconds']:.1f} s {v['megabytes']} MB" for k, v in builds.items())
        print(f"containers: images built: {parts}")
EOF
}

case "${1:-}" in
  prepare) prepare ;;
  install | daemon | base | wheels | images | arducopter) "step_$1" ;;
  up) up "${2:-}" ;;
  report) report ;;
  -h | --help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0" ;;
  *)
    echo "containers: unknown command '${1:-}' (one of prepare, install, daemon, base, wheels, images, arducopter, up, report; --help)" >&2
    exit 2
    ;;
esac
