# The simulated vehicle (sim_vehicle), serving MAVLink on TCP 5760 like ArduPilot SITL.
#   docker build -f docker/vehicle.Dockerfile -t icsrl-mav/vehicle .        (from the repo root)
#   docker run --rm -p 5760:5760 icsrl-mav/vehicle --lockstep --seed 4
# Offline (scripts/containers.sh): --build-arg BASE_IMAGE=icsrl-mav/base:bookworm
#   --build-arg PIP_SOURCE="--no-index --find-links /wheels", with the wheelhouse in docker/wheels/.
# The vehicle needs numpy and pymavlink only: no torch in this image.
ARG BASE_IMAGE=python:3.11-slim
# Stage 1 lists the dependencies from pyproject.toml; stage 2 installs them into /opt/venv only
# when that list changes (COPY --from is cached by content); the image keeps the venv, not the wheels.
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml docker/requirements.py /src/
RUN python3 /src/requirements.py /src/pyproject.toml numpy pymavlink > /requirements.txt

FROM ${BASE_IMAGE} AS dependencies
ARG PIP_SOURCE=""
ENV PATH=/opt/venv/bin:$PATH PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
RUN python3 -m venv /opt/venv
COPY docker/wheels/ /wheels/
COPY --from=requirements /requirements.txt /requirements.txt
RUN pip install ${PIP_SOURCE} -r /requirements.txt "setuptools>=68" && rm -rf /wheels

FROM ${BASE_IMAGE}
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
COPY --from=dependencies /opt/venv /opt/venv
COPY pyproject.toml README.md /app/
COPY icsrl_mav /app/icsrl_mav
COPY sim_vehicle /app/sim_vehicle
COPY docker/heartbeat_check.py /usr/local/bin/heartbeat_check.py
# Editable, so the package is imported from /app (the source checkout layout the code expects).
RUN pip install --no-index --no-deps --no-build-isolation -e /app \
    && chmod -R a+rX /app \
    && useradd --system --uid 10001 --no-create-home vehicle
USER vehicle
EXPOSE 5760
HEALTHCHECK --interval=2s --timeout=6s --start-period=5s --retries=15 \
    CMD ["python", "/usr/local/bin/heartbeat_check.py", "127.0.0.1:5760"]
ENTRYPOINT ["python", "-m", "sim_vehicle", "--tcp", "0.0.0.0:5760"]
CMD ["--lockstep"]
