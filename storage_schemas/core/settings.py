"""Settings: the data root, MLflow and Prefect locations, offline-safe defaults, in one place.

Every stage receives a `Settings` object explicitly (docs/architecture.md, rule 3);
`Settings.from_env()` is
the one place that maps the environment to concrete values.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

# Offline-safe settings measured in docs/design.md ("Offline-safe settings"). Applied with
# setdefault
# so a user can still override any of them from the shell.
OFFLINE_ENV: dict[str, str] = {
    "DO_NOT_TRACK": "true",  # exactly "true" for MLflow
    "MLFLOW_DISABLE_TELEMETRY": "true",
    "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false",  # else ~3 GiB of job workers
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT": "false",
    "HF_HUB_OFFLINE": "1",
    "TRANSFORMERS_OFFLINE": "1",
}


def apply_offline_env(environ: dict[str, str] | None = None) -> None:
    """Set the offline-safe Prefect/MLflow variables unless the user already set them."""
    env = os.environ if environ is None else environ
    for key, value in OFFLINE_ENV.items():
        env.setdefault(key, value)


def _is_uri(location: str) -> bool:
    return "://" in location


@dataclass(frozen=True)
class Settings:
    """Where gesturebot reads and writes.

    data_root: local folder or an fsspec/pyarrow URI (``s3://bucket/prefix``) holding every table.
    mlflow_tracking_uri: defaults to ``sqlite:///<data root>/mlflow.db`` (embedded, no server).
    mlflow_artifact_root: defaults to ``<data root>/mlruns``.
    s3_endpoint_url: for S3-compatible stores (MinIO, moto); None means AWS.
    """

    data_root: str = "data"
    mlflow_tracking_uri: str | None = None
    mlflow_artifact_root: str | None = None
    s3_endpoint_url: str | None = None
    storage_options: dict[str, str] = field(default_factory=dict, hash=False, compare=False)

    def __post_init__(self) -> None:
        if not self.data_root:
            raise ValueError("data_root must not be empty: set GESTUREBOT_DATA or pass a folder")
        if not _is_uri(self.data_root):
            object.__setattr__(self, "data_root", str(Path(self.data_root).expanduser().resolve()))
        if self.mlflow_tracking_uri is None:
            local = self.local_root or str(Path("data").resolve())
            object.__setattr__(self, "mlflow_tracking_uri", f"sqlite:///{local}/mlflow.db")
        if self.mlflow_artifact_root is None:
            root = self.data_root if _is_uri(self.data_root) else Path(self.data_root).as_uri()
            object.__setattr__(self, "mlflow_artifact_root", f"{root}/mlruns")

    @property
    def is_local(self) -> bool:
        return not _is_uri(self.data_root) or self.data_root.startswith("file://")

    @property
    def local_root(self) -> str | None:
        """The data root as a local path, or None when it lives on remote storage."""
        if not _is_uri(self.data_root):
            return self.data_root
        if self.data_root.startswith("file://"):
            return self.data_root.removeprefix("file://")
        return None

    def local_path(self, *parts: str) -> Path:
        """A local working path under the data root (media, caches); remote roots use ./data."""
        base = Path(self.local_root) if self.local_root else Path("data").resolve()
        return base.joinpath(*parts)

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None) -> Settings:
        env = os.environ if environ is None else environ
        endpoint = env.get("GESTUREBOT_S3_ENDPOINT_URL") or env.get("AWS_ENDPOINT_URL")
        options: dict[str, str] = {}
        if endpoint:
            options["endpoint_url"] = endpoint
        return cls(
            data_root=env.get("GESTUREBOT_DATA", "data"),
            mlflow_tracking_uri=env.get("MLFLOW_TRACKING_URI") or None,
            mlflow_artifact_root=env.get("GESTUREBOT_MLFLOW_ARTIFACTS") or None,
            s3_endpoint_url=endpoint,
            storage_options=options,
        )
