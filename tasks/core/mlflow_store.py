"""MLflow setup from `Settings`: where runs, artifacts and registered models live.

- tracking and registry URI: `settings.mlflow_tracking_uri` (default
  ``sqlite:///<data root>/mlflow.db``: embedded, no server; `mlflow server` for the UI);
- one experiment per show, ``gesturebot/<show>``, its artifacts under
  ``<settings.mlflow_artifact_root>/<show>`` (default ``<data root>/mlruns/<show>``);
- the offline-safe environment of docs/design.md (telemetry off, no job workers) is applied first.

Other stages call `start_run(settings, show, ...)` and log through the fluent `mlflow` API
inside it; `client(settings)` gives an `MlflowClient` bound to the same stores.

The embedded SQLite store is created safely (`ensure_store`): MLflow builds a new database
with a series of migrations, and a process killed half-way used to leave a database every
later run refused (`table _alembic_tmp_latest_metrics already exists`). Here the first set-up
runs under a file lock, in a temporary file renamed into place when complete, so the store is
either absent or whole; a half-made database left by an older version (no runs in it) is moved
aside and made again.
"""

from __future__ import annotations

import csv
import io as stdio
import logging
import math
import os
import sqlite3
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import mlflow
from mlflow import MlflowClient

from storage_schemas import layout
from storage_schemas.core.errors import StorageError
from storage_schemas.core.settings import Settings, apply_offline_env

log = logging.getLogger(__name__)

EXPERIMENT_PREFIX = "gesturebot"
PARAM_VALUE_LIMIT = 6000  # MLflow's maximum length of a parameter value
STORE_LOCK_TIMEOUT_S = 600.0  # another process creating the store waits this long at most
_READY: set[Path] = set()  # stores this process has checked or created


def sqlite_path(tracking_uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` tracking URI; None for any other store."""
    # SQLAlchemy's form: sqlite:///relative/path or sqlite:////absolute/path
    if not tracking_uri.startswith("sqlite:///"):
        return None
    location = unquote(urlparse(tracking_uri).path.removeprefix("/"))
    if location in ("", ":memory:"):
        return None
    return Path(location).absolute()


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _tables(db: sqlite3.Connection) -> set[str]:
    return {row[0] for row in db.execute("select name from sqlite_master where type='table'")}


def _incomplete(path: Path) -> bool:
    """True for a database an interrupted first set-up left: not at MLflow's schema head, or
    holding alembic's temporary tables, and without any run (so nothing is lost by redoing it).
    """
    from mlflow.store.db.utils import _get_latest_schema_revision

    # Read-write, not read-only: a process killed in the middle of a write (a training run
    # logging its metrics, kill -9) leaves a hot journal, which only a writable connection
    # rolls back; a read-only one fails ("attempt to write a readonly database") although
    # the store and its runs are intact. A store another process is writing waits (timeout).
    db = sqlite3.connect(path, timeout=STORE_LOCK_TIMEOUT_S)
    try:
        tables = _tables(db)
        version = (db.execute("select version_num from alembic_version").fetchone()
                   if "alembic_version" in tables else None)
        runs = db.execute("select count(*) from runs").fetchone()[0] if "runs" in tables else 0
    except sqlite3.OperationalError as exc:
        # Locked, or unreadable for a reason of its own: never evidence that the store is
        # half-made, so it is not moved aside (its runs would vanish from the user's view).
        raise StorageError(f"MLflow store {path}: cannot read it ({exc}); if no other "
                           "process is using it, check its permissions and rerun") from exc
    except sqlite3.DatabaseError:  # not even a database: a file cut short
        return True
    finally:
        db.close()
    broken = (version is None or version[0] != _get_latest_schema_revision()
              or any(t.startswith("_alembic_tmp") for t in tables))
    return broken and runs == 0


def ensure_store(settings: Settings) -> None:
    """Create the embedded SQLite tracking store once, safely under concurrency and kill -9.

    Other stores (a tracking server, Postgres) are MLflow's to manage and are left alone.
    """
    path = sqlite_path(settings.mlflow_tracking_uri or "")
    if path is None or path in _READY:
        return
    from filelock import FileLock, Timeout
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with FileLock(str(path.with_name(path.name + ".lock")), timeout=STORE_LOCK_TIMEOUT_S):
            # The lock holder died (kill -9): its temporary database is garbage.
            for stale in path.parent.glob(f".{path.name}.tmp-*"):
                stale.unlink(missing_ok=True)
            if path.exists() and _incomplete(path):
                aside = path.with_name(f"{path.name}.incomplete-{int(time.time())}")
                os.replace(path, aside)
                log.warning("MLflow store %s was left half-made by an interrupted set-up (no "
                            "runs in it); moved to %s and made again", path, aside)
            if not path.exists():
                temporary = _temporary(path)
                log.info("creating the MLflow store %s", path)
                store = SqlAlchemyStore(f"sqlite:///{temporary}", settings.mlflow_artifact_root)
                store.engine.dispose()
                with open(temporary, "rb+") as handle:
                    os.fsync(handle.fileno())
                os.replace(temporary, path)
    except Timeout:
        raise StorageError(
            f"MLflow store {path}: another process has been creating it for over "
            f"{STORE_LOCK_TIMEOUT_S:.0f} s; if none is running, delete "
            f"{path.name}.lock beside it and rerun") from None
    _READY.add(path)


def configure(settings: Settings) -> MlflowClient:
    """Point the process's MLflow tracking and registry at `settings`; return a client."""
    apply_offline_env()
    ensure_store(settings)
    mlflow.set_tracking_uri(settings.mlflow_tracking_uri)
    mlflow.set_registry_uri(settings.mlflow_tracking_uri)
    return client(settings)


def client(settings: Settings) -> MlflowClient:
    """An `MlflowClient` on the tracking/registry store of `settings`."""
    apply_offline_env()
    ensure_store(settings)
    return MlflowClient(tracking_uri=settings.mlflow_tracking_uri,
                        registry_uri=settings.mlflow_tracking_uri)


def experiment_name(show: str) -> str:
    return f"{EXPERIMENT_PREFIX}/{layout.validate_show_name(show, 'show')}"


def ensure_experiment(settings: Settings, show: str) -> str:
    """The id of the show's experiment, created with its artifact location if missing."""
    mlflow_client = client(settings)
    name = experiment_name(show)
    existing = mlflow_client.get_experiment_by_name(name)
    if existing is not None:
        return existing.experiment_id
    location = f"{settings.mlflow_artifact_root.rstrip('/')}/{layout.validate_id(show, 'show')}"
    return mlflow_client.create_experiment(name, artifact_location=location,
                                           tags={"gesturebot.show": show})


@contextmanager
def start_run(
    settings: Settings,
    show: str,
    *,
    run_name: str | None = None,
    run_id: str | None = None,
    tags: Mapping[str, str] | None = None,
) -> Iterator[mlflow.ActiveRun]:
    """An active MLflow run in the show's experiment; `run_id` resumes an existing run."""
    configure(settings)
    experiment_id = ensure_experiment(settings, show)
    with mlflow.start_run(run_id=run_id, experiment_id=None if run_id else experiment_id,
                          run_name=None if run_id else run_name,
                          tags=dict(tags or {})) as run:
        yield run


def flatten_params(value: Any, prefix: str = "") -> dict[str, str]:
    """A (nested) dataclass or mapping as flat MLflow params: {"model.hidden_size": "360"}."""
    if is_dataclass(value) and not isinstance(value, type):
        value = asdict(value)
    if isinstance(value, Mapping):
        flat: dict[str, str] = {}
        for key, item in value.items():
            flat.update(flatten_params(item, f"{prefix}{key}."))
        return flat
    return {prefix.rstrip("."): str(value)[:PARAM_VALUE_LIMIT]}


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "n/a" if math.isnan(value) else f"{value:.3f}"
    return str(value)


def markdown_table(rows: Sequence[Mapping[str, Any]], title: str | None = None) -> str:
    """Rows (same keys, in order) as a GitHub-flavoured Markdown table; floats to 3 decimals."""
    if not rows:
        return f"**{title}**\n\n(no rows)\n" if title else "(no rows)\n"
    columns = list(rows[0])
    lines = [f"**{title}**", ""] if title else []
    lines.append("| " + " | ".join(columns) + " |")
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    lines.extend("| " + " | ".join(_cell(row.get(c, "")) for c in columns) + " |" for row in rows)
    return "\n".join(lines) + "\n"


def csv_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Rows as CSV text with full float precision (the Markdown view rounds)."""
    buffer = stdio.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return buffer.getvalue()


def log_table(rows: Sequence[Mapping[str, Any]], name: str, title: str,
              artifact_dir: str = "tables") -> None:
    """Log rows to the active run as `<artifact_dir>/<name>.md` and `.csv`."""
    mlflow.log_text(markdown_table(rows, title), f"{artifact_dir}/{name}.md")
    mlflow.log_text(csv_table(rows), f"{artifact_dir}/{name}.csv")


# ---------------------------------------------------------------------------------------------
# Lineage: the run's datasets, and links between MLflow runs and Prefect runs

MLFLOW_UI_URL = "http://127.0.0.1:5000"  # `make mlflow-server` over the same store
PREFECT_FLOW_RUN_ID = "prefect.flow_run_id"
PREFECT_FLOW_RUN_NAME = "prefect.flow_run_name"
PREFECT_TASK_RUN_ID = "prefect.task_run_id"
PREFECT_FLOW_RUN_URL = "prefect.flow_run_url"


def log_sample_splits(splits: Mapping[str, Any], show: str, kind: str, method: str,
                      fingerprint: str, settings: Settings) -> None:
    """Log each split's samples as an MLflow dataset (`mlflow.log_input`) of the active run.

    The dataset is the list of sample ids, its source the `samples` Delta table; its digest
    the split's content fingerprint, so two runs on the same samples show the same dataset.
    """
    import mlflow.data
    import pandas as pd
    from mlflow.data.delta_dataset_source import DeltaDatasetSource

    # An explicit source: a bare path string is ambiguous to MLflow's source registry (it warns).
    source = DeltaDatasetSource(path=layout.table_uri(settings, "samples"))
    for split, samples in splits.items():
        if not len(samples):
            continue
        frame = pd.DataFrame({"sample_id": list(samples.sample_ids)})
        dataset = mlflow.data.from_pandas(
            frame, source=source, name=f"samples/{show}/{kind}/{method}/{split}",
            digest=samples.fingerprint()[:36])
        mlflow.log_input(dataset, context=split,
                         tags={"samples_fingerprint": fingerprint[:250]})


def run_url(settings: Settings, experiment_id: str, run_id: str) -> str:
    """Where the MLflow UI shows a run (the tracking server, or `make mlflow-server`)."""
    uri = settings.mlflow_tracking_uri
    base = uri.rstrip("/") if uri.startswith(("http://", "https://")) else MLFLOW_UI_URL
    return f"{base}/#/experiments/{experiment_id}/runs/{run_id}"


def prefect_run_tags() -> dict[str, str]:
    """MLflow tags naming the Prefect flow run and task run this code runs in ({} outside)."""
    from prefect.context import FlowRunContext, TaskRunContext

    tags: dict[str, str] = {}
    flow_context = FlowRunContext.get()
    if flow_context is not None and flow_context.flow_run is not None:
        flow_run = flow_context.flow_run
        tags[PREFECT_FLOW_RUN_ID] = str(flow_run.id)
        tags[PREFECT_FLOW_RUN_NAME] = flow_run.name
        ui = _prefect_ui_url()
        if ui:
            tags[PREFECT_FLOW_RUN_URL] = f"{ui}/runs/flow-run/{flow_run.id}"
    task_context = TaskRunContext.get()
    if task_context is not None:
        tags[PREFECT_TASK_RUN_ID] = str(task_context.task_run.id)
        tags.setdefault(PREFECT_FLOW_RUN_ID, str(task_context.task_run.flow_run_id))
    return tags


def _prefect_ui_url() -> str | None:
    from prefect.settings import get_current_settings

    ui = get_current_settings().ui_url
    return str(ui).rstrip("/") if ui else None


def artifact_key(text: str) -> str:
    """A Prefect artifact key (lower-case letters, digits, dashes) from free text."""
    return "-".join(filter(None, "".join(c if c.isalnum() else "-" for c in
                                         text.lower()).split("-")))[:100]


def publish_run_link(settings: Settings, run_id: str, key: str, description: str) -> str:
    """Inside a Prefect run: a link artifact to the MLflow run; the run's URL either way."""
    from prefect.artifacts import create_link_artifact
    from prefect.context import FlowRunContext, TaskRunContext

    run = client(settings).get_run(run_id)
    url = run_url(settings, run.info.experiment_id, run_id)
    if FlowRunContext.get() is not None or TaskRunContext.get() is not None:
        create_link_artifact(link=url, link_text=f"MLflow run {run_id[:8]}",
                             key=artifact_key(f"mlflow-{key}"), description=description)
    return url
