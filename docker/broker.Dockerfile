# Mosquitto, Debian's package, with the stack's config (docker/mosquitto.conf).
#   docker build -f docker/broker.Dockerfile -t icsrl-mav/broker .          (from the repo root)
# The official eclipse-mosquitto:2 image serves as well: mount docker/mosquitto.conf at
# /mosquitto/config/mosquitto.conf (see docs/containers.md).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
# apt-get clean: no downloaded .deb files or package caches in the layer (a debootstrapped base,
# unlike debian:bookworm-slim, has no docker-clean hook doing it; 76 MB of the layer otherwise).
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends mosquitto mosquitto-clients \
    && apt-get clean \
    && rm -rf /var/lib/apt/lists/*
COPY docker/mosquitto.conf /etc/mosquitto/icsrl-mav.conf
USER mosquitto
EXPOSE 1883
HEALTHCHECK --interval=2s --timeout=5s --start-period=2s --retries=15 \
    CMD ["mosquitto_sub", "-h", "127.0.0.1", "-p", "1883", "-t", "$SYS/broker/version", "-C", "1", "-W", "4"]
ENTRYPOINT ["mosquitto", "-c", "/etc/mosquitto/icsrl-mav.conf"]
