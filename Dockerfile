# One image for every pinnbot process; the command picks it:
#   python -m services.pinn | services.sim_robot | services.perception | services.orchestrator
#   | services.gateway | services.stack --router-only (the Python Zenoh router, offline override)
# docker-compose.yml builds it once (one tag) and runs each service from it.
#
# Standard path: python:3.11-slim from Docker Hub, packages from PyPI, torch's CPU wheel from
# PyTorch's public CPU index. Offline path (`make compose-up`, deploy/compose.sh): BASE_IMAGE is
# a Debian bookworm image made with debootstrap, PIP_INDEX_ARGS names the host's wheel stores
# served on loopback, deploy/ca-certificates/ holds the host's extra CA certificates.
ARG BASE_IMAGE=python:3.11-slim

# ---- build stage: the venv, installed and slimmed here; only /opt/venv goes on.
FROM ${BASE_IMAGE} AS build

ENV PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_DEFAULT_TIMEOUT=60 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

# requirements.txt pins torch==2.13.0: from PyPI alone pip would take the CUDA build (several GB);
# the CPU index offers 2.13.0+cpu, which pip prefers (a local version sorts above the plain one).
# The offline build replaces these arguments by the build secret `pip_index` (its loopback port
# changes with every build; a secret, unlike an ARG, does not invalidate the layer cache).
ARG PIP_INDEX_ARGS="--extra-index-url https://download.pytorch.org/whl/cpu"

# binutils (strip, readelf) for deploy/slim_venv.py: in this stage only, never in the image.
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends binutils >/dev/null

WORKDIR /app
COPY requirements.txt ./
# Certificates of a TLS-intercepting proxy, if the build needs them: trusted for this step only
# (bind-mounted, never in a layer). The directory is empty in git.
# The image runs the services, not the tests: the requirements from `# test tools` on (the test and
# offline tools: zenoh-ros2-sdk for the ROS 2 tests) are left out.
# Left out of the installed packages as well (about 0.4 GB): torch's C++ headers, test binaries
# and protoc (the services import torch, they compile nothing), pip itself, PyPI's data of
# pybullet beyond the two arms services/kinematics/urdf.py loads (BUNDLED), and pybullet's gym
# environments (pybullet_envs, imported by nothing here). deploy/slim_venv.py then strips the
# symbol tables of the shared objects that ship them (319 MB: pybullet, libtorch, llvmlite).
# The bytecode is compiled once on every core after the install (pip compiles file by file, on
# one), except for sympy, mpmath and networkx (about 65 MB of .pyc): torch needs them only for
# torch.compile and the ONNX exporter, which no service runs; an import of them would compile
# in memory.
RUN --mount=type=bind,source=deploy/ca-certificates,target=/tmp/extra-ca \
    --mount=type=bind,source=deploy/slim_venv.py,target=/tmp/slim_venv.py \
    --mount=type=secret,id=pip_index,required=false \
    set -eu; \
    index=$(cat /run/secrets/pip_index 2>/dev/null || echo "$PIP_INDEX_ARGS"); \
    extra=$(ls /tmp/extra-ca/*.crt 2>/dev/null || true); \
    for f in $extra; do cp "$f" /usr/local/share/ca-certificates/; done; \
    [ -z "$extra" ] || update-ca-certificates >/dev/null; \
    python3 -m venv "$VIRTUAL_ENV"; \
    sed '/^# test tools/,$d' requirements.txt > /tmp/requirements.txt; \
    pip install --no-compile --cert /etc/ssl/certs/ca-certificates.crt $index -r /tmp/requirements.txt; \
    python -c "import torch, sys; sys.exit('a CUDA torch was installed' if torch.version.cuda else 0)"; \
    site=$(python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])"); \
    rm -rf "$site/torch/include" "$site/torch/test" "$site/pybullet_envs" /tmp/requirements.txt; \
    find "$site/torch/bin" -mindepth 1 ! -name torch_shm_manager -exec rm -rf {} +; \
    find "$site/pybullet_data" -mindepth 1 -maxdepth 1 ! -name kuka_iiwa ! -name franka_panda \
        ! -name __init__.py ! -name __pycache__ -exec rm -rf {} +; \
    pip uninstall --quiet --yes pip; \
    python /tmp/slim_venv.py "$site"; \
    # Exit 1 when a file does not compile (a few packages ship such test data; pip skips them too).
    python -m compileall -q -j 0 -x '/site-packages/(sympy|mpmath|networkx)/' "$site" >/dev/null || true; \
    # What the services load, loaded once from the slimmed venv: a broken package fails the build.
    python -c "import torch, numba, zenoh, cv2, onnx, onnxruntime, pybullet, fastapi, uvicorn, rosbags, matplotlib; \
torch.ones(3) @ torch.ones(3); numba.njit(lambda x: x + 1)(1); pybullet.disconnect(physicsClientId=pybullet.connect(pybullet.DIRECT))"

# ---- the image: the base, the venv and the code.
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

WORKDIR /app
COPY --from=build /opt/venv /opt/venv

COPY pyproject.toml README.md ./
COPY services ./services
COPY rpa ./rpa

# The services run unprivileged; the model registry and the job store live in /data, where
# compose mounts the named volume (no VOLUME here: it would give every other container an
# anonymous volume that outlives it).
RUN useradd --create-home --uid 1000 pinnbot && mkdir -p /data && chown pinnbot /data
USER pinnbot
ENV PINNBOT_DATA_DIR=/data
# matplotlib's font cache, built once here instead of at every container's first plot.
RUN python -c "import matplotlib.font_manager"

CMD ["python", "-m", "services.gateway"]
