# The TaskAnchor policy server: `taskanchor serve`, HTTP + WebSocket on 8000, gRPC on 50051.
#
#   CPU (default):  docker build -t taskanchor .
#   CUDA:           docker build -t taskanchor:cuda \
#                     --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 \
#                     --build-arg BASE_IMAGE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu24.04 .
#                   docker run --gpus all -p 8000:8000 -p 50051:50051 taskanchor:cuda
#
# Settings come from TASKANCHOR_* variables (`docker run -e TASKANCHOR_API_KEY=...`), or as flags
# after the image name (`docker run taskanchor taskanchor serve --max-batch-size 32`).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# The CUDA base images carry no Python: take the distribution's there (3.11 or newer). Its
# version is the base image's choice, so the apt packages are not pinned.
# hadolint ignore=DL3008
RUN if ! command -v python3 > /dev/null; then \
        apt-get update \
        && apt-get install -y --no-install-recommends python3 python3-venv \
        && rm -rf /var/lib/apt/lists/*; \
    fi \
    && python3 -m venv /opt/venv \
    && groupadd --gid 10001 taskanchor \
    && useradd --create-home --uid 10001 --gid 10001 --shell /usr/sbin/nologin taskanchor

WORKDIR /opt/taskanchor

# torch first, from the PyTorch index of the build (CPU or CUDA), at the version constraints.txt
# pins; then the client and the server, which find it installed.
COPY constraints.txt ./
RUN python -m pip install --constraint constraints.txt --index-url "${TORCH_INDEX_URL}" torch
COPY client ./client
COPY server ./server
RUN python -m pip install --constraint constraints.txt "./client[grpc]" "./server[redis]"

USER 10001:10001
ENV TASKANCHOR_HOST=0.0.0.0 \
    TASKANCHOR_HTTP_PORT=8000 \
    TASKANCHOR_GRPC_PORT=50051
EXPOSE 8000 50051

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('TASKANCHOR_HTTP_PORT', '8000') + '/healthz', timeout=4)"]

CMD ["taskanchor", "serve"]
