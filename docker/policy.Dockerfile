# The policy: `icsrl fly` (the shipped ICS-RL ensemble by default) against a MAVLink vehicle.
#   docker build -f docker/policy.Dockerfile -t icsrl-mav/policy .          (from the repo root)
#   docker run --rm --network host icsrl-mav/policy fly --connect tcp:127.0.0.1:5760
# PyPI's torch is a multi-GB CUDA build, so by default torch comes from PyTorch's CPU index.
# Offline (scripts/containers.sh): --build-arg BASE_IMAGE=icsrl-mav/base:bookworm
#   --build-arg PIP_SOURCE="--no-index --find-links /wheels", with the wheelhouse in docker/wheels/.
ARG BASE_IMAGE=python:3.11-slim
# Stage 1 lists the dependencies from pyproject.toml; stage 2 installs them into /opt/venv only
# when that list changes (COPY --from is cached by content); the image keeps the venv, not the wheels.
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml docker/requirements.py /src/
RUN python3 /src/requirements.py /src/pyproject.toml > /requirements.txt

FROM ${BASE_IMAGE} AS dependencies
ARG PIP_SOURCE="--extra-index-url https://download.pytorch.org/whl/cpu"
ENV PATH=/opt/venv/bin:$PATH PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
RUN python3 -m venv /opt/venv
COPY docker/wheels/ /wheels/
COPY --from=requirements /requirements.txt /requirements.txt
RUN pip install ${PIP_SOURCE} -r /requirements.txt "setuptools>=68" && rm -rf /wheels

FROM ${BASE_IMAGE}
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    OMP_NUM_THREADS=1 MPLBACKEND=Agg
COPY --from=dependencies /opt/venv /opt/venv
COPY pyproject.toml README.md /app/
COPY icsrl_mav /app/icsrl_mav
COPY sim_vehicle /app/sim_vehicle
COPY policies /app/policies
# Editable, so the shipped policies/ are found beside the package (methods.REPO_ROOT = /app);
# readable by the image's user whatever modes the checkout gave the files.
RUN pip install --no-index --no-deps --no-build-isolation -e /app \
    && chmod -R a+rX /app \
    && useradd --system --uid 10002 --create-home --home-dir /home/pilot pilot \
    && mkdir /out && chown pilot /out
USER pilot
WORKDIR /home/pilot
VOLUME /out
ENTRYPOINT ["icsrl"]
CMD ["fly", "--help"]
