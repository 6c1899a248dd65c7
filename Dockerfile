# The gesturebot image: the project and its locked dependencies, the offline pose model baked in.
# Every service of infra/compose.yaml that runs gesturebot code (Prefect server and worker,
# MLflow, the Dask scheduler and workers) runs this image, so a flow run, a Dask task and a
# served model see the same code and versions. Nothing is installed when a container starts.
#
#   docker build -t gesturebot:dev .
#   docker compose -f infra/compose.yaml up -d --build
FROM python:3.11.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    # torch==2.13.0 from the CPU wheel index (PyPI's default Linux wheel pulls CUDA, ~GBs)
    PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu \
    GESTUREBOT_CACHE=/opt/gesturebot-cache \
    DO_NOT_TRACK=true \
    MLFLOW_DISABLE_TELEMETRY=true \
    MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false \
    PREFECT_SERVER_ANALYTICS_ENABLED=false \
    PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT=false

# libglib2.0-0: MediaPipe's native runtime; git: Prefect's optional git pull step.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libglib2.0-0 git \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/gesturebot
# Dependencies first (a layer that changes only with the lock), then the code.
COPY pyproject.toml constraints.txt requirements-nodeps.txt README.md LICENSE ./
COPY flows/__init__.py flows/__init__.py
COPY tasks/__init__.py tasks/__init__.py
COPY storage_schemas/__init__.py storage_schemas/__init__.py
COPY models/__init__.py models/__init__.py
RUN pip install -c constraints.txt -e . \
    && pip install --no-deps -c constraints.txt -r requirements-nodeps.txt \
    # the Postgres driver for MLflow's and Prefect's stores in compose (not a project dependency)
    && pip install psycopg2-binary==2.9.13
COPY flows flows
COPY tasks tasks
COPY storage_schemas storage_schemas
COPY models models
COPY infra infra
# The offline PoseLandmarker bundle (README "Pose stage"), built once into the image.
RUN python -m tasks.pose.bundle

# The project folder is the deployments' working directory (flows.deployment_steps).
CMD ["gesturebot", "--help"]
