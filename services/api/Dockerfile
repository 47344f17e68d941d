# The API image: FastAPI + Celery producer only (no numpy, torch or open3d).
# Built from the repository root: docker compose build api
#
# BASE_IMAGE is the runtime (python:3.11-slim, or a local stand-in where Docker Hub is out of
# reach: python -m scripts.docker_engine base-images).  BUILDER_IMAGE runs the install stage; it
# defaults to the same image and may add pip settings (a wheel directory) that stay out of the result.
ARG BASE_IMAGE=python:3.11-slim
ARG BUILDER_IMAGE=${BASE_IMAGE}

FROM ${BUILDER_IMAGE} AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3 -m venv /app/.venv
COPY requirements-api.txt /tmp/
# The list pins the whole closure (scripts/image_requirements.py); pip adds only what a marker asks
# for on this Python (async-timeout below 3.11.3), and pip check proves the set consistent.
RUN --mount=type=cache,target=/root/.cache/pip \
    /app/.venv/bin/pip install -r /tmp/requirements-api.txt \
    && /app/.venv/bin/pip check \
    && /app/.venv/bin/pip uninstall -y -q pip setuptools

FROM ${BASE_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PATH=/app/.venv/bin:$PATH
RUN useradd --create-home --uid 10001 marsprint && mkdir -p /data/artifacts && chown marsprint /data/artifacts
WORKDIR /app
COPY --from=build /app/.venv /app/.venv
COPY shared ./shared
COPY services/__init__.py ./services/__init__.py
COPY services/api ./services/api
USER marsprint
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=5 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
CMD ["python", "-m", "services.api"]
