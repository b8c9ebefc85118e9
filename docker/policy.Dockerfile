# The policy: `icsrl fly` (the shipped ICS-RL ensemble by default) against a MAVLink vehicle.
#   docker build -f docker/policy.Dockerfile -t icsrl-mav/policy .          (from the repo root)
#   docker run --rm --network host icsrl-mav/policy fly --connect tcp:127.0.0.1:5760
# PyPI's torch is a multi-GB CUDA build, so by default torch comes from PyTorch's CPU index.
#
# Everything down to the "shared with" line is word for word the start of vehicle.Dockerfile: the
# builder's cache makes it one set of layers under both images (the base, the requirement lists,
# /opt/venv with numpy and pymavlink), stored once; this image adds its other requirements on top.
# pip installs straight into the image's /opt/venv (no venv copied from a build stage); the tiny
# first stage only lists the requirements from pyproject.toml, so a pyproject.toml change that
# leaves them alone reinstalls nothing.
#   PIP_SOURCE  default: PyPI plus PyTorch's CPU index (the same default in both files, or the
#               layers would differ). Offline (scripts/containers.sh): --network host
#               --build-arg BASE_IMAGE=icsrl-mav/base:bookworm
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
# --- shared with vehicle.Dockerfile down to here ---

ENV OMP_NUM_THREADS=1 MPLBACKEND=Agg
COPY --from=requirements /requirements/policy.txt /requirements/
# The rest of the runtime requirements (CPU torch, no CUDA), bytecode for the modules icsrl imports
# (the rest of torch, sympy, scipy... compile in memory if ever imported), and in the same layer
# away with what no runtime path reads: torch's C++ headers and CMake files, its C++ test binaries
# (torch/test, and torch/bin but for torch_shm_manager, which torch.multiprocessing starts), and
# the test suites that numpy, scipy, sympy, matplotlib and networkx ship (`tests`; `testing` stays).
RUN pip install --no-compile ${PIP_SOURCE} -r /requirements/policy.txt \
    && python -c "import torch, torch.nn.functional, scipy.optimize, scipy.spatial, scipy.stats, \
matplotlib.pyplot, matplotlib.patches, matplotlib.lines, gymnasium, gymnasium.vector, \
safetensors.torch, onnx, onnxruntime, tqdm, aiomqtt" \
    && rm -rf /root/.cache \
    && site=$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') \
    && rm -rf "$site/torch/include" "$site/torch/share" "$site/torch/test" \
    && find "$site/torch/bin" -mindepth 1 -maxdepth 1 ! -name torch_shm_manager -exec rm -rf {} + \
    && for package in numpy scipy sympy matplotlib networkx; do \
        find "$site/$package" -type d -name tests -prune -exec rm -rf {} +; \
    done

COPY pyproject.toml README.md /app/
COPY icsrl_mav /app/icsrl_mav
COPY sim_vehicle /app/sim_vehicle
COPY policies /app/policies
# Editable, so the shipped policies/ are found beside the package (methods.REPO_ROOT = /app);
# bytecode compiled here (the image's user cannot write it); readable by that user whatever
# modes the checkout gave the files.
RUN pip install --no-index --no-deps --no-build-isolation -e /app \
    && python -m compileall -q /app/icsrl_mav /app/sim_vehicle \
    && chmod -R a+rX /app \
    && useradd --system --uid 10002 --create-home --home-dir /home/pilot pilot \
    && mkdir /out && chown pilot /out
USER pilot
WORKDIR /home/pilot
VOLUME /out
ENTRYPOINT ["icsrl"]
CMD ["fly", "--help"]
