# The simulated vehicle (sim_vehicle), serving MAVLink on TCP 5760 like ArduPilot SITL.
#   docker build -f docker/vehicle.Dockerfile -t icsrl-mav/vehicle .        (from the repo root)
#   docker run --rm -p 5760:5760 icsrl-mav/vehicle --lockstep --seed 4
# The vehicle needs numpy and pymavlink only: no torch in this image.
#
# Everything down to the "shared with" line is word for word the start of policy.Dockerfile: the
# builder's cache makes it one set of layers under both images (the base, the requirement lists,
# /opt/venv with numpy and pymavlink), stored once; the policy adds its other requirements on top.
# pip installs straight into the image's /opt/venv (no venv copied from a build stage); the tiny
# first stage only lists the requirements from pyproject.toml, so a pyproject.toml change that
# leaves them alone reinstalls nothing.
#   PIP_SOURCE  default: PyPI, plus PyTorch's CPU index for the policy's torch (the same default in
#               both files, or the layers would differ; the vehicle takes nothing from it).
#               Offline (scripts/containers.sh): --network host --build-arg BASE_IMAGE=icsrl-mav/base:bookworm
#               --build-arg PIP_SOURCE="--no-index --find-links http://127.0.0.1:PORT/", the host's
#               wheelhouse served over loopback, so no wheel is ever copied into a layer.
#   WHEELHOUSE  only a cache key: scripts/containers.sh passes a digest of the wheelhouse, so a new
#               wheelhouse reinstalls the dependencies (the requirement lists alone would not).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml docker/requirements.py /src/
RUN mkdir /requirements \
    && python3 /src/requirements.py /src/pyproject.toml numpy pymavlink > /requirements/vehicle.txt \
    && python3 /src/requirements.py /src/pyproject.toml > /requirements/policy.txt

FROM ${BASE_IMAGE}
ARG PIP_SOURCE="--extra-index-url https://download.pytorch.org/whl/cpu"
ARG WHEELHOUSE=""
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
COPY --from=requirements /requirements/vehicle.txt /requirements/
# --no-compile, then bytecode only for the modules the images import, written by importing them
# (not for all of pymavlink's dialects: a smaller layer and a faster install).
RUN python3 -m venv /opt/venv \
    && pip install --no-compile ${PIP_SOURCE} -r /requirements/vehicle.txt "setuptools>=68" \
    && python -c "import numpy, pymavlink.mavutil, pymavlink.dialects.v20.ardupilotmega"
# --- shared with policy.Dockerfile down to here ---

COPY pyproject.toml README.md /app/
COPY icsrl_mav /app/icsrl_mav
COPY sim_vehicle /app/sim_vehicle
COPY docker/heartbeat_check.py /usr/local/bin/heartbeat_check.py
# Editable, so the package is imported from /app (the source checkout layout the code expects);
# its bytecode compiled here, since the image's user cannot write it.
RUN pip install --no-index --no-deps --no-build-isolation -e /app \
    && python -m compileall -q /app/icsrl_mav /app/sim_vehicle \
    && chmod -R a+rX /app \
    && useradd --system --uid 10001 --no-create-home vehicle
USER vehicle
EXPOSE 5760
HEALTHCHECK --interval=2s --timeout=6s --start-period=5s --retries=15 \
    CMD ["python", "/usr/local/bin/heartbeat_check.py", "127.0.0.1:5760"]
ENTRYPOINT ["python", "-m", "sim_vehicle", "--tcp", "0.0.0.0:5760"]
CMD ["--lockstep"]
