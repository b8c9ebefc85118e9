# Mosquitto, Debian's package, with the stack's config (docker/mosquitto.conf).
#   docker build -f docker/broker.Dockerfile -t icsrl-mav/broker .          (from the repo root)
# The official eclipse-mosquitto:2 image serves as well: mount docker/mosquitto.conf at
# /mosquitto/config/mosquitto.conf (see docs/containers.md).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends mosquitto mosquitto-clients \
    && rm -rf /var/lib/apt/lists/*
COPY docker/mosquitto.conf /etc/mosquitto/icsrl-mav.conf
USER mosquitto
EXPOSE 1883
HEALTHCHECK --interval=2s --timeout=5s --start-period=2s --retries=15 \
    CMD ["mosquitto_sub", "-h", "127.0.0.1", "-p", "1883", "-t", "$SYS/broker/version", "-C", "1", "-W", "4"]
ENTRYPOINT ["mosquitto", "-c", "/etc/mosquitto/icsrl-mav.conf"]
