# The stack with the real autopilot: ArduCopter SITL (docker/arducopter.Dockerfile) in place of
# sim_vehicle, a Mosquitto broker, and the policy (`icsrl fly`, the shipped ICS-RL ensemble) flying
# one mission against it. ArduPilot knows no hostiles, so the policy runs the scenario's hostiles
# and referee itself (--threats sim:SEED); the vehicle, its flight control and its EKF are
# ArduPilot's, in real time x ICSRL_SPEEDUP (no lockstep). From the repo root, once
# `bash scripts/containers.sh arducopter` has staged the binary in build/arducopter-sitl/:
#   docker compose -f docker/compose.arducopter.yaml -p icsrl-ardu up --build --exit-code-from policy
# The policy container exits 0 when the mission succeeds (icsrl fly's exit codes, docs/fly.md).
# Logs: the `flight` volume, or ICSRL_OUT=/abs/path (writable by uid 10002). docs/containers.md.
services:
  arducopter:
    image: ${ICSRL_ARDUCOPTER_IMAGE:-icsrl-mav/arducopter}
    build:
      # a folder holding `arducopter` and `copter.parm` (scripts/containers.sh arducopter fills it;
      # with ARDUPILOT_SOURCE=git it may be empty); the Dockerfile's path is relative to it
      context: ../build/arducopter-sitl
      dockerfile: ../../docker/arducopter.Dockerfile
      args:
        BASE_IMAGE: ${ARDUCOPTER_BASE_IMAGE:-debian:bookworm-slim}
        ARDUPILOT_SOURCE: ${ARDUPILOT_SOURCE:-bundle}
    # the image's entry point stays SITL's parent and passes SIGTERM on; init reaps as in the other services
    init: true
    command: ["--speedup", "${ICSRL_SPEEDUP:-5}", "-I0", "--home", "${ICSRL_HOME:--35.363261,149.165230,584,353}"]
    healthcheck:
      # its MAVLink port listens (no connection made: the simulation starts with the policy's)
      test: ["CMD", "/bin/sh", "-c", "grep -q '^ *[0-9]*: [0-9A-F]*:1680 [0-9A-F]*:0000 0A ' /proc/net/tcp"]
      interval: 2s
      timeout: 3s
      retries: 30
      start_period: 2s

  broker:
    image: ${ICSRL_BROKER_IMAGE:-icsrl-mav/broker}
    build:
      context: ..
      dockerfile: docker/broker.Dockerfile
      args:
        BASE_IMAGE: ${BROKER_BASE_IMAGE:-debian:bookworm-slim}
    init: true
    volumes:
      - ./mosquitto.conf:/mosquitto/config/mosquitto.conf:ro
    healthcheck:
      test: ["CMD", "mosquitto_sub", "-h", "127.0.0.1", "-p", "1883", "-t", "$$SYS/broker/version", "-C", "1", "-W", "4"]
      interval: 2s
      timeout: 5s
      retries: 30
      start_period: 2s

  policy:
    image: ${ICSRL_POLICY_IMAGE:-icsrl-mav/policy}
    build:
      context: ..
      dockerfile: docker/policy.Dockerfile
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    init: true
    depends_on:
      arducopter:
        condition: service_healthy
      broker:
        condition: service_healthy
    command:
      - fly
      - --connect
      - tcp:arducopter:5760
      - --method
      - ics
      - --threats
      - sim:${ICSRL_SEED:-4711}
      - --scenario
      - ${ICSRL_SCENARIO:-static}
      - --on-exit
      - land
      - --log
      - /out
      - --json
      - /out/summary.json
      - --publish
      - mqtt://broker:1883/icsrl?client_id=icsrl-policy
    volumes:
      - ${ICSRL_OUT:-flight}:/out

volumes:
  flight:
