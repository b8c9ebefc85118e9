# The whole stack: sim_vehicle (lockstep) serving MAVLink, a Mosquitto broker, and the policy
# (`icsrl fly`, the shipped ICS-RL ensemble) flying one seeded mission. From the repo root:
#   docker compose -f docker/compose.yaml -p icsrl-mav up --build --exit-code-from policy
# The policy container exits 0 when the mission succeeds (icsrl fly's exit codes, docs/fly.md) and
# --exit-code-from hands that code to the shell. Logs: the `flight` volume, or a host folder
# (ICSRL_OUT=/abs/path, writable by the container's uid 10002). Offline builds and the variables:
# docs/containers.md.
services:
  vehicle:
    image: ${ICSRL_VEHICLE_IMAGE:-icsrl-mav/vehicle}
    build:
      context: ..
      dockerfile: docker/vehicle.Dockerfile
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    init: true
    command: ["--lockstep", "--scenario", "${ICSRL_SCENARIO:-static}", "--seed", "${ICSRL_SEED:-4}", "--epoch", "1700000000"]
    healthcheck:
      # the TCP port accepts a client and a first HEARTBEAT arrives (docker/heartbeat_check.py)
      test: ["CMD", "python", "/usr/local/bin/heartbeat_check.py", "127.0.0.1:5760"]
      interval: 2s
      timeout: 6s
      retries: 30
      start_period: 5s

  broker:
    image: ${ICSRL_BROKER_IMAGE:-icsrl-mav/broker}
    build:
      context: ..
      dockerfile: docker/broker.Dockerfile
      args:
        BASE_IMAGE: ${BROKER_BASE_IMAGE:-debian:bookworm-slim}
    init: true
    volumes:
      # where the official image (ICSRL_BROKER_IMAGE=eclipse-mosquitto:2) reads its config; ours has it built in
      - ./mosquitto.conf:/mosquitto/config/mosquitto.conf:ro
    healthcheck:
      # the broker's port answers MQTT: a retained $SYS topic arrives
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
      vehicle:
        condition: service_healthy
      broker:
        condition: service_healthy
    # Decisions on icsrl/decisions and vehicle state on icsrl/vehicle at the broker (docs/mqtt.md).
    command:
      - fly
      - --connect
      - tcp:vehicle:5760
      - --scenario
      - ${ICSRL_SCENARIO:-static}
      - --seed
      - ${ICSRL_SEED:-4}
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
