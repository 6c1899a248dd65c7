"""The container definitions, checked statically (no Docker daemon in CI): one project image
with the lock and nothing installed at start, pinned images, health checks, a Prefect worker,
endpoints that are service names."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((REPO / "infra" / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]
ONE_SHOT = {"create-bucket"}


def _command(service: dict) -> str:
    parts = [service.get("command") or "", service.get("entrypoint") or ""]
    return " ".join(" ".join(p) if isinstance(p, list) else str(p) for p in parts)


def test_every_image_is_pinned_and_gesturebot_runs_the_project_image() -> None:
    for name, service in SERVICES.items():
        image = service["image"]
        assert ":" in image and not image.endswith(":latest"), (name, image)
        assert "pip install" not in _command(service), name
        if image.startswith("gesturebot:"):
            assert service["build"] == {"context": "..", "dockerfile": "Dockerfile"}, name
    ours = {n for n, s in SERVICES.items() if s["image"].startswith("gesturebot:")}
    assert {"prefect-server", "prefect-worker", "mlflow", "dask-scheduler",
            "dask-worker"} <= ours


def test_long_running_services_have_health_checks_and_wait_for_them() -> None:
    for name, service in SERVICES.items():
        if name not in ONE_SHOT:
            assert "test" in service.get("healthcheck", {}), name
        for needed, condition in (service.get("depends_on") or {}).items():
            wanted = ("service_completed_successfully" if needed in ONE_SHOT
                      else "service_healthy")
            assert condition == {"condition": wanted}, (name, needed)


def test_the_worker_runs_deployments_on_the_cluster_with_service_endpoints() -> None:
    worker = SERVICES["prefect-worker"]
    assert "worker start" in _command(worker) and "--pool gesturebot" in _command(worker)
    env = worker["environment"]
    assert env["GESTUREBOT_TASK_RUNNER"] == "dask"
    for key in ("PREFECT_API_URL", "GESTUREBOT_S3_ENDPOINT_URL", "AWS_ENDPOINT_URL",
                "MLFLOW_TRACKING_URI", "GESTUREBOT_DASK_ADDRESS"):
        assert "127.0.0.1" not in env[key] and "localhost" not in env[key], key
    assert env["GESTUREBOT_DATA"].startswith("s3://")
    assert SERVICES["dask-worker"]["environment"]["DASK_DISTRIBUTED__WORKER__DAEMON"] == "False"
    # no local path shared between the gesturebot containers: the data root is on MinIO
    for name in ("prefect-worker", "dask-worker"):
        assert not SERVICES[name].get("volumes"), name
    for service in SERVICES.values():  # published ports on loopback only
        for port in service.get("ports", []):
            assert port.startswith("127.0.0.1:"), port


def test_the_dockerfile_installs_the_lock_and_bakes_the_pose_model() -> None:
    text = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11\.\d+-slim", text, re.M)
    assert "pip install -c constraints.txt -e ." in text
    assert "-r requirements-nodeps.txt" in text
    assert "python -m tasks.pose.bundle" in text
    assert "COPY infra infra" in text  # the manifests the deployments name
