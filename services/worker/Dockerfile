# The worker image: the whole pipeline (OpenCV, Open3D, pymeshlab, torch) and the Celery worker.
# Built from the repository root: docker compose build worker
#
# BASE_IMAGE / BUILDER_IMAGE: as in services/api/Dockerfile.  TORCH_INDEX_URL is PyPI's stand-in for
# torch's "+cpu" build (PyTorch's CPU wheel index); pass it empty where a wheel directory of the
# builder image serves torch instead.
ARG BASE_IMAGE=python:3.11-slim
ARG BUILDER_IMAGE=${BASE_IMAGE}

# Open3D links libEGL and libGL, pymeshlab's filter plugins libOpenGL: the GL vendor-neutral
# dispatch libraries (glvnd) are enough to load them, as nothing renders.  Debian's libegl1 and
# libgl1 depend on Mesa and LLVM (~170 MB), so only their own libraries go to the final image.
FROM ${BASE_IMAGE} AS glvnd
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1 \
    && mkdir -p /opt/glvnd \
    && dpkg -L libegl1 libgl1 libglx0 | grep '\.so' | xargs -I{} cp -P {} /opt/glvnd/ \
    && rm -rf /var/lib/apt/lists/*

FROM ${BUILDER_IMAGE} AS build
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
# At /app/.venv: scripts/setup_extras.sh installs into .venv/bin/python, as on a developer machine.
RUN python3 -m venv /app/.venv
COPY requirements-worker.txt ./
# The list pins the whole closure (scripts/image_requirements.py); pip adds only what a marker asks
# for on this Python (async-timeout below 3.11.3), and pip check proves the set consistent.
# --no-compile: bytecode is written later for the modules a worker actually imports (~40 MB, not ~280).
RUN --mount=type=cache,target=/root/.cache/pip \
    .venv/bin/pip install --no-compile ${TORCH_INDEX_URL:+--extra-index-url "$TORCH_INDEX_URL"} \
        -r requirements-worker.txt \
    && .venv/bin/pip check
COPY requirements.txt ./
COPY scripts/setup_extras.sh ./scripts/setup_extras.sh
# MC-CNN, libsgm (--no-deps: their declared extras are unused) and the PSMNet weights.
RUN --mount=type=cache,target=/root/.cache/pip PIP_NO_COMPILE=1 bash scripts/setup_extras.sh \
    && .venv/bin/pip uninstall -y -q pip
# What no worker loads (~500 MB): the packages' test suites, C/C++ headers and static libraries
# (nothing is compiled here), browser source maps, torch's test binaries, Open3D's TensorFlow and
# PyTorch ops (open3d.ml) and GUI resources (nothing renders with Open3D); wheels' duplicate
# libraries become hard links.  The smoke step below proves the rest suffices.
RUN site=.venv/lib/python3.11/site-packages \
    && find $site -depth -type d -name tests -exec rm -rf {} + \
    && find $site -type f \( -name '*.h' -o -name '*.hpp' -o -name '*.a' -o -name '*.js.map' \) -delete \
    && rm -rf $site/torch/include $site/torch/test $site/open3d/resources \
        $site/open3d/open3d_tf_ops.so $site/open3d/open3d_torch_ops.so \
    && find $site/torch/bin -type f ! -name torch_shm_manager -delete \
    && { ! command -v hardlink >/dev/null || hardlink -q .venv; }

FROM ${BASE_IMAGE}
# Run-time libraries of the wheels: glvnd (libGLdispatch, libOpenGL) and libX11 under the libEGL,
# libGL and libGLX copied below, libgomp (OpenCV, Open3D, torch), libusb (Open3D).  tini: the
# worker is not PID 1, so a SIGKILL of it ends the container and the restart policy applies.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libglvnd0 libopengl0 libx11-6 libgomp1 libusb-1.0-0 tini \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb
COPY --from=glvnd /opt/glvnd/ /usr/local/lib/glvnd/
RUN echo /usr/local/lib/glvnd > /etc/ld.so.conf.d/glvnd.conf && ldconfig
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PATH=/app/.venv/bin:$PATH \
    MARSPRINT_WEIGHTS_DIR=/app/weights
RUN useradd --create-home --uid 10001 marsprint && mkdir -p /data/artifacts && chown marsprint /data/artifacts
WORKDIR /app
COPY --from=build /app/.venv /app/.venv
COPY --from=build /app/weights /app/weights
COPY pyproject.toml ./
COPY shared ./shared
COPY services ./services
COPY scripts/worker_smoke.py ./scripts/
# Bytecode for what a worker imports (as root: the venv is read-only to the worker's user).
RUN PYTHONDONTWRITEBYTECODE= python -m scripts.worker_smoke --imports-only
USER marsprint
# Every pipeline module imports, and a small synthetic job runs to a watertight print in every
# format: a missing system library fails the build here, not every job at run time.
RUN python -m scripts.worker_smoke
HEALTHCHECK --interval=30s --timeout=20s --start-period=30s --retries=3 \
    CMD ["sh", "-c", "celery -A services.worker.celery_app inspect ping --timeout 10 | grep -q \"@$(hostname): OK\""]
ENTRYPOINT ["tini", "--"]
CMD ["python", "-m", "celery", "-A", "services.worker.celery_app", "worker", "--queues", "cpu", "--loglevel", "INFO"]
