# marsprint: `docker compose up --build`, then
#   curl -F left=@left.png -F right=@right.png localhost:8000/v1/jobs
# Scale CPU workers with `docker compose up --scale worker=N`; add a GPU worker with
# `docker compose --profile gpu up`.  `make up` runs the same commands as local processes
# (scripts/localrun.py reads this file), so the two stay in step.
name: marsprint

# Knobs pass through from the caller's environment; an unset one arrives empty and Settings
# (shared/config.py, env_ignore_empty) applies its own default, so no default is restated here.
x-service-env: &service-env
  MARSPRINT_REDIS_URL: redis://redis:6379/0
  MARSPRINT_ARTIFACT_BACKEND: ${MARSPRINT_ARTIFACT_BACKEND:-}
  MARSPRINT_ARTIFACT_DIR: /data/artifacts
  MARSPRINT_S3_ENDPOINT: ${MARSPRINT_S3_ENDPOINT:-}
  MARSPRINT_S3_BUCKET: ${MARSPRINT_S3_BUCKET:-}
  MARSPRINT_JOB_RETENTION_S: ${MARSPRINT_JOB_RETENTION_S:-}
  MARSPRINT_JOB_TIME_LIMIT_S: ${MARSPRINT_JOB_TIME_LIMIT_S:-}
  MARSPRINT_VISIBILITY_TIMEOUT_S: ${MARSPRINT_VISIBILITY_TIMEOUT_S:-}
  MARSPRINT_JOB_LEASE_S: ${MARSPRINT_JOB_LEASE_S:-}
  MARSPRINT_WORKER_HEARTBEAT_S: ${MARSPRINT_WORKER_HEARTBEAT_S:-}
  MARSPRINT_API_KEYS: ${MARSPRINT_API_KEYS:-}
  MARSPRINT_MAX_ACTIVE_JOBS_PER_KEY: ${MARSPRINT_MAX_ACTIVE_JOBS_PER_KEY:-}
  MARSPRINT_CORS_ORIGINS: ${MARSPRINT_CORS_ORIGINS:-}
  PYTHONUNBUFFERED: "1"

# Base images are build arguments: Docker Hub's by default; where it is out of reach,
# `python -m scripts.docker_engine base-images` builds local ones and prints the variables to set.
x-build-args: &build-args
  BASE_IMAGE: ${MARSPRINT_BASE_IMAGE:-python:3.11-slim}
  BUILDER_IMAGE: ${MARSPRINT_BUILDER_IMAGE:-${MARSPRINT_BASE_IMAGE:-python:3.11-slim}}

x-worker-build: &worker-build
  context: .
  dockerfile: services/worker/Dockerfile
  args:
    <<: *build-args
    # torch's CPU build comes from PyTorch's CPU wheel index; empty where a wheel directory serves it.
    TORCH_INDEX_URL: ${MARSPRINT_TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}

services:
  redis:
    image: ${MARSPRINT_REDIS_IMAGE:-redis:7.2-alpine}
    # Append-only file, fsync every second: queued jobs and records survive a restart.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build:
      context: .
      dockerfile: services/api/Dockerfile
      args: *build-args
    command: ["python", "-m", "services.api"]
    environment:
      <<: *service-env
      MARSPRINT_API_HOST: 0.0.0.0
      MARSPRINT_API_PORT: "8000"
    ports:
      - "${MARSPRINT_API_PORT:-8000}:8000"
    volumes:
      - artifacts:/data/artifacts
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  worker:
    build: *worker-build
    command: ["python", "-m", "celery", "-A", "services.worker.celery_app", "worker", "--queues", "cpu", "--loglevel", "INFO"]
    environment:
      <<: *service-env
      MARSPRINT_WORKER_CONCURRENCY: ${MARSPRINT_WORKER_CONCURRENCY:-}
    volumes:
      - artifacts:/data/artifacts
    depends_on:
      redis:
        condition: service_healthy
    # Celery's warm shutdown finishes the running job; give it the time a job may take.
    stop_grace_period: 60s
    restart: unless-stopped

  worker-gpu:
    profiles: ["gpu"]
    build: *worker-build
    command: ["python", "-m", "celery", "-A", "services.worker.celery_app", "worker", "--queues", "gpu", "--hostname", "gpu@%h", "--loglevel", "INFO"]
    environment:
      <<: *service-env
      MARSPRINT_WORKER_CONCURRENCY: "1"
      MARSPRINT_DEVICE: cuda
    volumes:
      - artifacts:/data/artifacts
    depends_on:
      redis:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  redis-data:
  artifacts:
