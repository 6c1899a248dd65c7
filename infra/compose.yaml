# Scale-out services for gesturebot (docs/design.md "Scale-out"): the same flows, other settings.
#
#   docker compose -f infra/compose.yaml up -d
#   export PREFECT_API_URL=http://127.0.0.1:4200/api
#   export GESTUREBOT_DATA=s3://gesturebot/data GESTUREBOT_S3_ENDPOINT_URL=http://127.0.0.1:9000
#   export AWS_ACCESS_KEY_ID=gesturebot AWS_SECRET_ACCESS_KEY=gesturebot-secret
#   export MLFLOW_TRACKING_URI=http://127.0.0.1:5000 MLFLOW_S3_ENDPOINT_URL=http://127.0.0.1:9000
#   export GESTUREBOT_DASK_ADDRESS=tcp://127.0.0.1:8786      # tasks on the Dask cluster
#   python -m flows.services deploy && python -m flows.services worker
#
# Prefect server and MLflow keep their state in Postgres; tables, persisted task results' data
# and MLflow artifacts live in S3 (MinIO here, any S3-compatible store in production). Dask
# workers need this repository installed (same image as the flow runs: build one from the repo
# with `pip install -c constraints.txt -e .` and set DASK_IMAGE). Every port is published on
# 127.0.0.1 only; put a reverse proxy with authentication in front for a shared deployment.
# Nothing here is gesturebot code: stock images of Postgres, Prefect, MLflow, MinIO and Dask.

name: gesturebot

x-offline: &offline
  DO_NOT_TRACK: "true"
  PREFECT_SERVER_ANALYTICS_ENABLED: "false"
  PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT: "false"
  MLFLOW_DISABLE_TELEMETRY: "true"
  MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"

services:
  postgres:
    image: postgres:16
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

  prefect-server:
    image: prefecthq/prefect:3.9.4-python3.11
    command: ["prefect", "server", "start", "--host", "0.0.0.0", "--port", "4200"]
    environment:
      <<: *offline
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://gesturebot:gesturebot@postgres:5432/prefect
      PREFECT_UI_API_URL: http://127.0.0.1:4200/api
    ports: ["127.0.0.1:4200:4200"]
    depends_on:
      postgres: {condition: service_healthy}

  minio:
    image: minio/minio:latest
    command: ["server", "/data", "--address", ":9000", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: gesturebot
      MINIO_ROOT_PASSWORD: gesturebot-secret
    volumes:
      - minio:/data
    ports: ["127.0.0.1:9000:9000", "127.0.0.1:9001:9001"]

  create-bucket:
    image: minio/mc:latest
    depends_on: [minio]
    entrypoint: ["/bin/sh", "-c",
                 "until mc alias set local http://minio:9000 gesturebot gesturebot-secret; do sleep 1; done; mc mb --ignore-existing local/gesturebot"]

  mlflow:
    image: ghcr.io/mlflow/mlflow:v3.18.0
    # the stock image lacks the Postgres and S3 clients
    entrypoint: ["/bin/sh", "-c",
                 "pip install -q psycopg2-binary boto3 && exec mlflow server --host 0.0.0.0 --port 5000 --workers 2 --backend-store-uri postgresql://gesturebot:gesturebot@postgres:5432/mlflow --artifacts-destination s3://gesturebot/mlruns --serve-artifacts"]
    environment:
      <<: *offline
      MLFLOW_S3_ENDPOINT_URL: http://minio:9000
      AWS_ACCESS_KEY_ID: gesturebot
      AWS_SECRET_ACCESS_KEY: gesturebot-secret
    ports: ["127.0.0.1:5000:5000"]
    depends_on:
      postgres: {condition: service_healthy}
      create-bucket: {condition: service_completed_successfully}

  dask-scheduler:
    image: ${DASK_IMAGE:-ghcr.io/dask/dask:latest}
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    ports: ["127.0.0.1:8786:8786", "127.0.0.1:8787:8787"]

  dask-worker:
    image: ${DASK_IMAGE:-ghcr.io/dask/dask:latest}
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1"]
    environment:
      # stages run process pools of their own: worker processes must not be daemonic
      DASK_DISTRIBUTED__WORKER__DAEMON: "False"
      GESTUREBOT_DATA: s3://gesturebot/data
      GESTUREBOT_S3_ENDPOINT_URL: http://minio:9000
      AWS_ACCESS_KEY_ID: gesturebot
      AWS_SECRET_ACCESS_KEY: gesturebot-secret
    deploy:
      replicas: 2
    depends_on: [dask-scheduler]

volumes:
  postgres:
  minio:
