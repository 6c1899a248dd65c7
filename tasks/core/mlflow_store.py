"""MLflow setup from `Settings`: where runs, artifacts and registered models live.

- tracking and registry URI: `settings.mlflow_tracking_uri` (default
  ``sqlite:///<data root>/mlflow.db``: embedded, no server; `mlflow server` for the UI);
- one experiment per show, ``gesturebot/<show>``, its artifacts under
  ``<settings.mlflow_artifact_root>/<show>`` (default ``<data root>/mlruns/<show>``);
- the offline-safe environment of docs/design.md (telemetry off, no job workers) is applied first.

Other stages call `start_run(settings, show, ...)` and log through the fluent `mlflow` API
inside it; `client(settings)` gives an `MlflowClient` bound to the same stores.
"""

from __future__ import annotations

import csv
import io as stdio
import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from typing import Any

import mlflow
from mlflow import MlflowClient

from storage_schemas import layout
from storage_schemas.core.settings import Settings, apply_offline_env

EXPERIMENT_PREFIX = "gesturebot"
PARAM_VALUE_LIMIT = 6000  # MLflow's maximum length of a parameter value


def configure(settings: Settings) -> MlflowClient:
    """Point the process's MLflow tracking and registry at `settings`; return a client."""
    apply_offline_env()
    mlflow.set_tracking_uri(settings.mlflow_tracking_uri)
    mlflow.set_registry_uri(settings.mlflow_tracking_uri)
    return client(settings)


def client(settings: Settings) -> MlflowClient:
    """An `MlflowClient` on the tracking/registry store of `settings`."""
    apply_offline_env()
    return MlflowClient(tracking_uri=settings.mlflow_tracking_uri,
                        registry_uri=settings.mlflow_tracking_uri)


def experiment_name(show: str) -> str:
    return f"{EXPERIMENT_PREFIX}/{layout.validate_id(show, 'show')}"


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
