# One image for the five pinnbot services; the command picks the service:
#   python -m services.pinn | services.sim_robot | services.perception | services.orchestrator | services.gateway
# docker-compose.yml builds it once and runs each service from it.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# requirements.txt pins torch==2.13.0; from PyPI alone pip picks the CUDA build (several GB).
# Pass the CPU wheel index of PyTorch as TORCH_INDEX_URL to get the CPU build instead:
#   docker compose build --build-arg TORCH_INDEX_URL=<that index URL>
ARG TORCH_INDEX_URL=""

WORKDIR /app
COPY requirements.txt ./
RUN if [ -n "$TORCH_INDEX_URL" ]; then \
        pip install --extra-index-url "$TORCH_INDEX_URL" -r requirements.txt; \
    else \
        pip install -r requirements.txt; \
    fi

COPY pyproject.toml README.md ./
COPY services ./services
COPY rpa ./rpa

# The services run unprivileged; the model registry and the job store live in /data, a volume.
RUN useradd --create-home --uid 1000 pinnbot && mkdir -p /data && chown pinnbot /data
USER pinnbot
ENV PINNBOT_DATA_DIR=/data
VOLUME ["/data"]

CMD ["python", "-m", "services.gateway"]
