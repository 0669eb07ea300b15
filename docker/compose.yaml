# CloudVision scale-out: two server replicas behind nginx, MinIO for map files, PostgreSQL for
# map and job metadata, Prometheus (profile "monitoring").
#
#   cp docker/env.example docker/.env    # then set real secrets and API keys
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml --profile monitoring up -d
#
# The API is on http://localhost:8080 (nginx); see docs/DEPLOY.md.

x-server: &server
  image: cloudvision:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  environment:
    CLOUDVISION_STORE_BACKEND: cloud
    CLOUDVISION_DATABASE_URL: postgresql://cloudvision:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}@postgres:5432/cloudvision
    CLOUDVISION_S3_ENDPOINT_URL: http://minio:9000
    CLOUDVISION_S3_BUCKET: cloudvision-maps
    CLOUDVISION_S3_REGION: us-east-1
    AWS_ACCESS_KEY_ID: ${MINIO_ROOT_USER:-cloudvision}
    AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD in docker/.env}
    CLOUDVISION_API_KEYS_FILE: /run/secrets/api_keys
    CLOUDVISION_CACHE_DIR: /var/lib/cloudvision/cache
    CLOUDVISION_JOB_LEASE_S: "30"
    CLOUDVISION_MAX_UPLOAD_BYTES: "4294967296"
    OMP_NUM_THREADS: "2"
  secrets:
    - api_keys
  depends_on:
    postgres:
      condition: service_healthy
    minio:
      condition: service_healthy
  expose:
    - "8000"
  stop_grace_period: 30s
  deploy:
    resources:
      limits:
        cpus: "2"
        memory: 8g

services:
  server-1:
    <<: *server
    hostname: server-1
    volumes:
      - cache-1:/var/lib/cloudvision

  server-2:
    <<: *server
    hostname: server-2
    volumes:
      - cache-2:/var/lib/cloudvision

  nginx:
    image: nginx:1.27-alpine
    restart: unless-stopped
    ports:
      - "${CLOUDVISION_HTTP_PORT:-8080}:8080"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    depends_on:
      - server-1
      - server-2
    healthcheck:
      test: ["CMD", "wget", "-qO-", "http://127.0.0.1:8080/nginx-health"]
      interval: 15s
      timeout: 3s
      retries: 3

  postgres:
    image: postgres:16-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: cloudvision
      POSTGRES_DB: cloudvision
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U cloudvision -d cloudvision"]
      interval: 5s
      timeout: 3s
      retries: 20

  minio:
    image: minio/minio:RELEASE.2024-12-18T13-15-44Z
    restart: unless-stopped
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-cloudvision}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD in docker/.env}
    volumes:
      - minio:/data
    ports:
      - "127.0.0.1:9001:9001"  # console, loopback only
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:9000/minio/health/live"]
      interval: 5s
      timeout: 3s
      retries: 20

  prometheus:
    image: prom/prometheus:v2.55.1
    profiles: ["monitoring"]
    restart: unless-stopped
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      - server-1
      - server-2

secrets:
  api_keys:
    file: ${CLOUDVISION_API_KEYS_FILE:-./api-keys.json}

volumes:
  cache-1:
  cache-2:
  pgdata:
  minio:
  prometheus:
