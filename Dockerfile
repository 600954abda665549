# syntax=docker/dockerfile:1
# InteRACT forecasting service: the runtime image (ONNX Runtime, FastAPI, gRPC; no torch).
#
#   docker build -t interact-forecast:0.1.0 .
#   docker run --rm -p 8000:8000 -p 50051:50051 interact-forecast:0.1.0
#
# The model store is baked in at /app/model_store. To serve another one, mount it and point
# INTERACT_MODEL_STORE at it:
#
#   docker run --rm -p 8000:8000 -p 50051:50051 \
#       -v "$PWD/model_store:/models:ro" -e INTERACT_MODEL_STORE=/models interact-forecast:0.1.0
#
# Every server setting is an INTERACT_* environment variable (server/config.py); arguments after the
# image name are passed to interact-server as flags (e.g. `--workers 2`). See deploy/README.md.

ARG PYTHON_IMAGE=python:3.11-slim

# --- builder: the project and its runtime dependencies into /opt/venv --------------------------------
FROM ${PYTHON_IMAGE} AS builder

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY deploy/docker/install.sh /usr/local/bin/interact-install
COPY pyproject.toml README.md ./
COPY server ./server
COPY interact ./interact
COPY clients/python/forecast_proto ./clients/python/forecast_proto
# Dependencies come from pyproject.toml alone: `pip install .`, no extras.
RUN sh /usr/local/bin/interact-install /opt/venv /src

# --- runtime: the venv, the model store, a non-root user ---------------------------------------------
FROM ${PYTHON_IMAGE} AS runtime

LABEL org.opencontainers.image.title="interact-forecast" \
      org.opencontainers.image.description="Action-conditioned human motion forecasting (InteRACT) on ONNX Runtime" \
      org.opencontainers.image.licenses="MIT"

# libgomp1: pinocchio's Python module links the system OpenMP runtime (the wheels bring everything else).
# tini: PID 1 that hands SIGTERM on to the server and reaps children.
# Debian's current versions of both are wanted, so they are not pinned.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 tini \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 interact \
    && useradd --system --uid 10001 --gid interact --no-create-home --home-dir /nonexistent \
       --shell /usr/sbin/nologin interact

COPY --from=builder /opt/venv /opt/venv
COPY model_store /app/model_store

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    INTERACT_HTTP_HOST=0.0.0.0 \
    INTERACT_HTTP_PORT=8000 \
    INTERACT_GRPC_HOST=0.0.0.0 \
    INTERACT_GRPC_PORT=50051 \
    INTERACT_MODEL_STORE=/app/model_store

WORKDIR /app
# Numeric, so that Kubernetes' runAsNonRoot can check it.
USER 10001:10001

EXPOSE 8000 50051
STOPSIGNAL SIGTERM

# Ready = the model is loaded and warmed up. urllib raises on anything but 2xx, and the check fails.
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/v2/health/ready' % os.environ.get('INTERACT_HTTP_PORT', '8000'), timeout=2)"]

ENTRYPOINT ["tini", "--", "interact-server"]
CMD []
