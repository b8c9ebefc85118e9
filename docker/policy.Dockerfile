# The policy: `icsrl fly` (the shipped ICS-RL ensemble by default) against a MAVLink vehicle.
#   docker build -f docker/policy.Dockerfile -t icsrl-mav/policy .          (from the repo root)
#   docker run --rm --network host icsrl-mav/policy fly --connect tcp:127.0.0.1:5760
# PyPI's torch is a multi-GB CUDA build, so by default torch comes from PyTorch's CPU index.
# Offline (scripts/containers.sh): --build-arg BASE_IMAGE=icsrl-mav/base:bookworm
#   --build-arg PIP_SOURCE="--no-index --find-links /wheels", with the wheelhouse in docker/wheels/.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
ARG PIP_SOURCE="--extra-index-url https://download.pytorch.org/whl/cpu"
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    OMP_NUM_THREADS=1 MPLBACKEND=Agg
RUN python3 -m venv /opt/venv
COPY docker/wheels/ /wheels/
COPY pyproject.toml docker/requirements.py /app/
RUN python /app/requirements.py /app/pyproject.toml > /tmp/requirements.txt \
    && pip install ${PIP_SOURCE} -r /tmp/requirements.txt "setuptools>=68" \
    && rm -rf /wheels /tmp/requirements.txt
COPY README.md /app/
COPY icsrl_mav /app/icsrl_mav
COPY sim_vehicle /app/sim_vehicle
COPY policies /app/policies
# Editable, so the shipped policies/ are found beside the package (methods.REPO_ROOT = /app).
RUN pip install --no-index --no-deps --no-build-isolation -e /app \
    && useradd --system --uid 10002 --create-home --home-dir /home/pilot pilot \
    && mkdir /out && chown pilot /out
USER pilot
WORKDIR /home/pilot
VOLUME /out
ENTRYPOINT ["icsrl"]
CMD ["fly", "--help"]
