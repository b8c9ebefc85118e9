# ArduCopter SITL, the real ArduPilot autopilot, serving MAVLink on TCP 5760 (SERIAL0; 5762 and
# 5763 are SERIAL1 and SERIAL2 once the simulation runs). The simulation starts when the first
# client connects to 5760 and the port takes the next client after one closes.
#
# The build context is a folder holding the `arducopter` binary and ArduPilot's `copter.parm`:
#   bash scripts/containers.sh arducopter    stages them in build/arducopter-sitl/ (from
#                                            ICSRL_ARDUCOPTER_SITL or the bundle in
#                                            ICSRL_SITL_BUNDLES) and builds icsrl-mav/arducopter:local
#   docker build -f docker/arducopter.Dockerfile -t icsrl-mav/arducopter build/arducopter-sitl
#   docker run --rm -p 5760:5760 icsrl-mav/arducopter                (then connect tcp:127.0.0.1:5760)
# On its base the image adds the binary, the defaults, a start-up shell and a scratch folder (4.3 MB):
# no venv, no Python packages, no build tools (debian:bookworm-slim has no Python at all; the
# offline base's python3 is there for the images sharing it). The binary needs only libc, libm,
# libstdc++ and libgcc_s (Debian's libstdc++6, which apt itself needs, so every Debian base has it;
# installed here if a base lacks it).
#
#   ARDUPILOT_SOURCE  bundle (default): copy the prebuilt binary from the build context.
#                     git: clone ArduPilot at ARDUPILOT_COMMIT and build it here
#                     (`./waf configure --board sitl && ./waf copter`, about 12 min on 2 cores;
#                     needs network access: the Debian mirror, GitHub, PyPI). The context may
#                     then be any folder, e.g. `docker/`. The toolchain stays in the build stage.
#                     Not verified by the project's tests (they build offline, from the bundle).
#   ARDUPILOT_COMMIT  the commit the bundle was built from (ArduPilot master, 2025-07-21).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE} AS autopilot
ARG ARDUPILOT_SOURCE=bundle
ARG ARDUPILOT_COMMIT=90700977c553d2dfd95a305acf1c3e098e4d9477
ARG ARDUPILOT_REPO=https://github.com/ArduPilot/ardupilot.git
COPY . /stage/
RUN set -e; \
    if [ "$ARDUPILOT_SOURCE" = git ]; then \
        apt-get update; \
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends ca-certificates \
            g++ gcc make pkg-config git python3-venv python3-dev libxml2-dev libxslt1-dev; \
        python3 -m venv /tmp/waf-venv; \
        /tmp/waf-venv/bin/pip install "empy==3.3.4" pexpect future lxml pymavlink dronecan; \
        git clone --filter=blob:none --no-checkout "$ARDUPILOT_REPO" /src/ardupilot; \
        cd /src/ardupilot; \
        git checkout "$ARDUPILOT_COMMIT"; \
        git submodule update --init --recursive modules/waf modules/mavlink modules/littlefs \
            modules/lwip modules/DroneCAN/DSDL modules/DroneCAN/dronecan_dsdlc modules/DroneCAN/libcanard \
            modules/DroneCAN/pydronecan; \
        PATH=/tmp/waf-venv/bin:$PATH ./waf configure --board sitl --no-submodule-update; \
        PATH=/tmp/waf-venv/bin:$PATH ./waf copter; \
        cp build/sitl/bin/arducopter Tools/autotest/default_params/copter.parm /stage/; \
    elif [ "$ARDUPILOT_SOURCE" != bundle ]; then \
        echo "ARDUPILOT_SOURCE is bundle or git, not '$ARDUPILOT_SOURCE'" >&2; exit 1; \
    fi; \
    if [ ! -x /stage/arducopter ] || [ ! -f /stage/copter.parm ]; then \
        echo "the build context holds no executable arducopter and copter.parm" \
            "(bash scripts/containers.sh arducopter stages them; or ARDUPILOT_SOURCE=git)" >&2; \
        exit 1; \
    fi

FROM ${BASE_IMAGE}
# Debian's libstdc++6 if the base lacks it (apt needs it, so Debian bases have it; no network then).
RUN if ! ldconfig -p | grep -q 'libstdc++\.so\.6 '; then \
        apt-get update \
        && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libstdc++6 \
        && apt-get clean && rm -rf /var/lib/apt/lists/*; \
    fi \
    && useradd --system --uid 10003 --home-dir /var/lib/arducopter --create-home arducopter \
    && printf '%s\n' '#!/bin/sh' \
        '# The image'"'"'s PID 1: ArduCopter SITL as its child. It exits when its parent does, so this' \
        '# shell stays, and as PID 1 it would ignore a SIGTERM that comes before it sets its handler' \
        '# (seen right after the first connection); here the signal is passed on at once.' \
        'child=' \
        'trap '"'"'[ -n "$child" ] && kill -TERM "$child" 2>/dev/null'"'"' TERM INT' \
        '/opt/arducopter/arducopter --model + --defaults /opt/arducopter/copter.parm "$@" &' \
        'child=$!' \
        'wait "$child"; status=$?' \
        'while kill -0 "$child" 2>/dev/null; do wait "$child"; status=$?; done' \
        'exit "$status"' >/usr/local/bin/arducopter-sitl \
    && chmod 0755 /usr/local/bin/arducopter-sitl
COPY --from=autopilot /stage/arducopter /stage/copter.parm /opt/arducopter/
# it runs here at build time: every library it links against is in the image
RUN /opt/arducopter/arducopter --help >/dev/null
USER arducopter
# the scratch folder: eeprom.bin and logs/ (dataflash .BIN) land here
WORKDIR /var/lib/arducopter
EXPOSE 5760 5762 5763
# The port listens (a LISTEN socket on 5760 in the container's /proc/net/tcp): no connection is
# made, so the check neither starts the simulation nor takes a place in the port's queue while
# the policy flies. 1680 is 5760 in hex.
HEALTHCHECK --interval=2s --timeout=3s --start-period=2s --retries=15 \
    CMD ["/bin/sh", "-c", "grep -q '^ *[0-9]*: [0-9A-F]*:1680 [0-9A-F]*:0000 0A ' /proc/net/tcp"]
# `arducopter --model + --defaults copter.parm` with CMD's options, under a shell that stays its
# parent and passes SIGTERM on (/usr/local/bin/arducopter-sitl, above); `docker stop` ends it at once.
ENTRYPOINT ["/usr/local/bin/arducopter-sitl"]
CMD ["--speedup", "5", "-I0", "--home", "-35.363261,149.165230,584,353"]
