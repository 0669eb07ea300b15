# CloudVision localization server: CPU image, no torch in the serving path.
# Build from the repository root:  docker build -f docker/Dockerfile -t cloudvision:latest .
FROM python:3.11-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY cloudvision ./cloudvision
COPY client ./client
COPY mapstore ./mapstore
COPY server ./server
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --upgrade pip wheel \
 && /opt/venv/bin/pip install ".[server,cloud]"

FROM python:3.11-slim-bookworm
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgomp1 curl \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/cloudvision --create-home cloudvision
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=2 \
    CLOUDVISION_STORE_DIR=/var/lib/cloudvision/store \
    CLOUDVISION_CACHE_DIR=/var/lib/cloudvision/cache
USER cloudvision
WORKDIR /var/lib/cloudvision
# the embedded store (local backend) or the map cache (cloud backend): keep it on a volume
VOLUME ["/var/lib/cloudvision"]
EXPOSE 8000
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8000/healthz || exit 1
CMD ["cloudvision", "serve", "--host", "0.0.0.0", "--port", "8000"]
