"""Local services, one command each, bound to 127.0.0.1 with the offline settings (docs/design.md).

    python -m flows.services prefect-server   # Prefect API + UI on 127.0.0.1:4200 (SQLite)
    python -m flows.services worker           # a `process` worker on the `gesturebot` pool
    python -m flows.services deploy           # every deployment in infra/prefect.yaml
    python -m flows.services mlflow           # MLflow UI on 127.0.0.1:5000
    eval "$(python -m flows.services env)"    # the same environment in your shell

Each command replaces this process with the service (`os.execvpe`, argument lists, no shell), so
Ctrl-C and SIGTERM reach the service itself: a worker started with `&` from a non-interactive
shell ignores SIGINT (docs/design.md), start it in the foreground or under a process manager.
The data root, MLflow store and S3 endpoint come from `GESTUREBOT_DATA`, `MLFLOW_TRACKING_URI`,
`GESTUREBOT_MLFLOW_ARTIFACTS` and `GESTUREBOT_S3_ENDPOINT_URL`
(storage_schemas.core.settings.Settings.from_env).
"""

from __future__ import annotations

import os
import shlex
import shutil
import sys
from pathlib import Path

import typer

from flows.runtime import resolve_settings, worker_env
from storage_schemas.core.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parents[1]
PREFECT_FILE = REPO_ROOT / "infra" / "prefect.yaml"
WORK_POOL = "gesturebot"
HOST = "127.0.0.1"

app = typer.Typer(help=__doc__.splitlines()[0], no_args_is_help=True,
                  pretty_exceptions_enable=False)


def _executable(name: str) -> str:
    """The console script `name` from this interpreter's environment (the venv), else PATH."""
    beside = Path(sys.executable).with_name(name)
    found = str(beside) if beside.exists() else shutil.which(name)
    if found is None:
        raise ConfigError(f"cannot find the `{name}` command: run `make setup` first")
    return found


def _exec(argv: list[str], env: dict[str, str]) -> None:
    os.chdir(REPO_ROOT)  # prefect.yaml and the manifests it names are relative to the repo
    sys.stdout.flush()  # exec replaces the process: what was printed must be out first
    sys.stderr.flush()
    os.execvpe(argv[0], argv, env)


def service_env() -> dict[str, str]:
    """The environment every service and flow run shares (offline, API URL, data root)."""
    settings = resolve_settings()
    env = worker_env(settings)
    if settings.s3_endpoint_url:
        env.setdefault("MLFLOW_S3_ENDPOINT_URL", settings.s3_endpoint_url)
    return env


@app.command("prefect-server")
def prefect_server(port: int = typer.Option(4200, help="port on 127.0.0.1")) -> None:
    """Prefect server (API + UI) on 127.0.0.1; SQLite unless PREFECT_API_DATABASE_CONNECTION_URL."""
    env = service_env()
    env["PREFECT_API_URL"] = f"http://{HOST}:{port}/api"
    _exec([_executable("prefect"), "server", "start", "--host", HOST, "--port", str(port)], env)


@app.command()
def worker(
    pool: str = typer.Option(WORK_POOL, help="work pool (created as type `process` if absent)"),
    limit: int = typer.Option(1, help="flow runs at a time (tasks still run in parallel)"),
    run_once: bool = typer.Option(False, help="pick up what is scheduled, run it, exit"),
) -> None:
    """A `process` worker: each flow run is a subprocess with this environment."""
    argv = [_executable("prefect"), "worker", "start", "--pool", pool, "--type", "process",
            "--install-policy", "never", "--limit", str(limit)]
    _exec([*argv, "--run-once"] if run_once else argv, service_env())


def ensure_work_pool(pool: str = WORK_POOL) -> bool:
    """Create the `process` work pool unless it exists (True when it was created).

    `make deploy` may run before any worker has started (the README's order): the pool is made
    here with the process worker's default job template, as `prefect work-pool create --type
    process` would, and an existing pool (and its settings) is left untouched.
    """
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.actions import WorkPoolCreate
    from prefect.exceptions import ObjectAlreadyExists, ObjectNotFound
    from prefect.workers.process import ProcessWorker

    with get_client(sync_client=True) as client:
        try:
            client.read_work_pool(pool)
            return False
        except ObjectNotFound:
            pass
        try:
            client.create_work_pool(WorkPoolCreate(
                name=pool, type=ProcessWorker.type,
                base_job_template=ProcessWorker.get_default_base_job_template()))
        except ObjectAlreadyExists:  # created meanwhile by a worker or another deploy
            return False
    return True


@app.command()
def deploy(
    name: list[str] = typer.Option([], help="deploy only these (e.g. build-dataset/synth)"),
    pool: str = typer.Option(WORK_POOL, help="work pool (created as type `process` if absent)"),
) -> None:
    """Register the deployments of infra/prefect.yaml with the Prefect server.

    The work pool is created first when it does not exist yet. The deployments hold no path of
    this machine: each worker runs the flows of the gesturebot installed beside it
    (flows/deployment_steps.py).
    """
    from prefect.settings import PREFECT_API_URL, temporary_settings

    env = service_env()
    with temporary_settings({PREFECT_API_URL: env["PREFECT_API_URL"]}):
        created = ensure_work_pool(pool)
    typer.echo(f"work pool {pool!r}: {'created' if created else 'exists'}")
    argv = [_executable("prefect"), "--no-prompt", "deploy", "--prefect-file", str(PREFECT_FILE)]
    selection = [arg for n in name for arg in ("--name", n)] or ["--all"]
    _exec([*argv, *selection], env)


@app.command()
def mlflow(port: int = typer.Option(5000, help="port on 127.0.0.1")) -> None:
    """MLflow UI/tracking server over the data root's embedded store and artifact root."""
    from tasks.core.mlflow_store import ensure_store

    settings = resolve_settings()
    ensure_store(settings)  # the embedded store made safely (kill -9), before the server opens it
    argv = [_executable("mlflow"), "server", "--host", HOST, "--port", str(port),
            "--backend-store-uri", str(settings.mlflow_tracking_uri),
            "--default-artifact-root", str(settings.mlflow_artifact_root), "--workers", "1"]
    _exec(argv, service_env())


@app.command()
def env() -> None:
    """Print `export` lines for the shared environment: eval "$(python -m flows.services env)"."""
    keys = ("PREFECT_API_URL", "GESTUREBOT_DATA", "PREFECT_RESULTS_LOCAL_STORAGE_PATH",
            "MLFLOW_TRACKING_URI", "MLFLOW_S3_ENDPOINT_URL", "DO_NOT_TRACK",
            "MLFLOW_DISABLE_TELEMETRY", "MLFLOW_SERVER_ENABLE_JOB_EXECUTION",
            "PREFECT_SERVER_ANALYTICS_ENABLED", "PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT")
    values = service_env()
    for key in keys:
        if values.get(key):
            typer.echo(f"export {key}={shlex.quote(values[key])}")


if __name__ == "__main__":
    app()
