# Scale-out services for gesturebot (docs/design.md "Scale-out"): the same flows, other settings.
#
#   docker compose -f infra/compose.yaml up -d --build      # builds the project image (../Dockerfile)
#   docker compose -f infra/compose.yaml exec prefect-worker python -m flows.services deploy
#   docker compose -f infra/compose.yaml exec prefect-worker \
#       prefect deployment run build-dataset/synth --watch
#
# Every service that runs gesturebot code uses ONE image built from this repository's Dockerfile
# (the project, its lock and the offline pose model; nothing is pip-installed at start), so the
# Prefect worker's flow runs, the Dask workers' tasks and MLflow see the same code and versions.
# State: Prefect and MLflow in Postgres; tables, media, models, checkpoints and MLflow artifacts
# in S3 (MinIO here, any S3-compatible store in production). Every endpoint below is a service
# name, resolved inside the compose network on the machine that uses it. Images are pinned;
# every long-running service has a health check and starts only when what it needs is healthy.
# Ports are published on 127.0.0.1 only: put a reverse proxy with authentication in front of a
# shared deployment.

name: gesturebot

x-offline: &offline
  DO_NOT_TRACK: "true"
  PREFECT_SERVER_ANALYTICS_ENABLED: "false"
  PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT: "false"
  MLFLOW_DISABLE_TELEMETRY: "true"
  MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"

x-s3: &s3
  AWS_ACCESS_KEY_ID: gesturebot
  AWS_SECRET_ACCESS_KEY: gesturebot-secret
  AWS_DEFAULT_REGION: us-east-1

# What every gesturebot process (flow runs, Dask tasks) needs to find the shared state.
x-gesturebot-env: &gesturebot-env
  <<: [*offline, *s3]
  PREFECT_API_URL: http://prefect-server:4200/api
  GESTUREBOT_DATA: s3://gesturebot/data
  GESTUREBOT_S3_ENDPOINT_URL: http://minio:9000
  # the same endpoint under the AWS tools' name: Prefect's result storage (s3fs) reads it
  AWS_ENDPOINT_URL: http://minio:9000
  MLFLOW_TRACKING_URI: http://mlflow:5000
  MLFLOW_S3_ENDPOINT_URL: http://minio:9000
  GESTUREBOT_DASK_ADDRESS: tcp://dask-scheduler:8786
  # stages run process pools of their own: Dask worker processes must not be daemonic
  DASK_DISTRIBUTED__WORKER__DAEMON: "False"

x-gesturebot: &gesturebot
  image: gesturebot:${GESTUREBOT_IMAGE_TAG:-dev}
  build:
    context: ..
    dockerfile: Dockerfile
  environment: *gesturebot-env
  # No shared volume: every file of the data root lives on MinIO; each container works on
  # its own copy (storage_schemas/files.py), as containers on separate machines would.
  restart: unless-stopped

# A health check that GETs a URL with the image's Python (no curl in slim images).
x-http-check: &http-check
  interval: 10s
  timeout: 5s
  retries: 30
  start_period: 30s

services:
  postgres:
    image: postgres:16.4-bookworm
    environment:
      POSTGRES_USER: gesturebot
      POSTGRES_PASSWORD: gesturebot
      POSTGRES_DB: prefect
    volumes:
      - postgres:/var/lib/postgresql/data
      # a second database for MLflow, created on first start
      - ./postgres-init.sql:/docker-entrypoint-initdb.d/10-mlflow.sql:ro
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "gesturebot"]
      interval: 5s
      retries: 20
    restart: unless-stopped

  minio:
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: ["server", "/data", "--address", ":9000", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: gesturebot
      MINIO_ROOT_PASSWORD: gesturebot-secret
    volumes:
      - minio:/data
    ports: ["127.0.0.1:9000:9000", "127.0.0.1:9001:9001"]
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      retries: 30
    restart: unless-stopped

  # One-shot: the bucket, created with boto3 from the project image (waits for MinIO).
  create-bucket:
    <<: *gesturebot
    restart: "no"
    command: ["python", "-c", "import boto3, botocore; s3 = boto3.client('s3', endpoint_url='http://minio:9000');\ntry: s3.create_bucket(Bucket='gesturebot')\nexcept botocore.exceptions.ClientError as e:\n    assert 'BucketAlreadyOwnedByYou' in str(e), e"]
    depends_on:
      minio: {condition: service_healthy}

  prefect-server:
    <<: *gesturebot
    command: ["prefect", "server", "start", "--host", "0.0.0.0", "--port", "4200"]
    environment:
      <<: *offline
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://gesturebot:gesturebot@postgres:5432/prefect
      PREFECT_UI_API_URL: http://127.0.0.1:4200/api
    ports: ["127.0.0.1:4200:4200"]
    healthcheck:
      <<: *http-check
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:4200/api/health', timeout=4)"]
    depends_on:
      postgres: {condition: service_healthy}

  mlflow:
    <<: *gesturebot
    command: ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000", "--workers", "2",
              "--backend-store-uri", "postgresql://gesturebot:gesturebot@postgres:5432/mlflow",
              "--artifacts-destination", "s3://gesturebot/mlruns", "--serve-artifacts"]
    ports: ["127.0.0.1:5000:5000"]
    healthcheck:
      <<: *http-check
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:5000/health', timeout=4)"]
    depends_on:
      postgres: {condition: service_healthy}
      create-bucket: {condition: service_completed_successfully}

  dask-scheduler:
    <<: *gesturebot
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    ports: ["127.0.0.1:8786:8786", "127.0.0.1:8787:8787"]
    healthcheck:
      <<: *http-check
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8787/health', timeout=4)"]

  dask-worker:
    <<: *gesturebot
    # one task at a time per worker: each pose/render task runs a process pool of its own
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1", "--nworkers", "1"]
    deploy:
      replicas: 2
    healthcheck:
      <<: *http-check
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('dask-scheduler', 8786), 4)"]
    depends_on:
      dask-scheduler: {condition: service_healthy}
      create-bucket: {condition: service_completed_successfully}

  # Runs the deployments (infra/prefect.yaml); its flow runs put their tasks on the Dask cluster.
  prefect-worker:
    <<: *gesturebot
    environment:
      <<: *gesturebot-env
      GESTUREBOT_TASK_RUNNER: dask
    command: ["prefect", "worker", "start", "--pool", "gesturebot", "--type", "process",
              "--install-policy", "never", "--limit", "1", "--with-healthcheck"]
    healthcheck:
      <<: *http-check
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8080/health', timeout=4)"]
    depends_on:
      prefect-server: {condition: service_healthy}
      mlflow: {condition: service_healthy}
      dask-scheduler: {condition: service_healthy}

volumes:
  postgres:
  minio:
