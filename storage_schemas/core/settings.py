"""Settings: the data root, MLflow and Prefect locations, offline-safe defaults, in one place.

Every stage receives a `Settings` object explicitly (docs/architecture.md, rule 3). This module
is the one place that reads the environment: `ENV_VARS` declares every variable gesturebot
reads (its default and meaning; the README's "Settings" table lists the same), and `env(name)`
is how any module reads one. `Settings.from_env()` maps them to concrete locations.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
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


# Every environment variable gesturebot reads: name -> (default, meaning). Stage settings
# are not here: they live in each show's manifest (tasks/sources/build_config.py).
ENV_VARS: dict[str, tuple[str | None, str]] = {
    "GESTUREBOT_DATA": ("data", "data root (a folder or s3://bucket/prefix)"),
    "MLFLOW_TRACKING_URI": (None, "MLflow tracking store (default sqlite:///<data root>/"
                                  "mlflow.db)"),
    "GESTUREBOT_MLFLOW_ARTIFACTS": (None, "MLflow artifact location (default <data root>/mlruns)"),
    "GESTUREBOT_S3_ENDPOINT_URL": (None, "S3-compatible endpoint (MinIO, moto)"),
    "AWS_ENDPOINT_URL": (None, "the same, as the AWS tools name it (GESTUREBOT_S3_... wins)"),
    "GESTUREBOT_CACHE": ("~/.cache/gesturebot",
                         "the offline pose bundle and its source wheel, shared by data roots; "
                         "the parsed imports of the code (cache keys)"),
    "GESTUREBOT_TASK_RUNNER": (None, "threads (default) or dask (prefect-dask)"),
    "GESTUREBOT_DASK_ADDRESS": (None, "an existing Dask scheduler (implies dask)"),
    "GESTUREBOT_WORKERS": ("2", "task-runner threads, or LocalCluster worker processes"),
    "GESTUREBOT_DEMO_EPISODES": ("2", "make demo: rendered Synth Show episodes"),
    "GESTUREBOT_DEMO_EPISODE_S": ("20", "make demo: length of a rendered episode (s)"),
    "GESTUREBOT_DEMO_FAST_EPISODES": ("60", "make demo: ground-truth (fast mode) episodes"),
    "GESTUREBOT_DEMO_EPOCHS": ("150", "make demo: most training epochs"),
    "GESTUREBOT_DEMO_TEXT": (None, "make demo: the sentence the avatar says"),
    "GESTUREBOT_DEMO_BROADCAST": ("1", "make demo: rendered episodes per broadcast condition "
                                  "(sound + camera cuts, split screen, third person); 0: none"),
    "GESTUREBOT_NATIVE_LOG": (None, "all: keep MediaPipe/LiteRT's informational stderr lines"),
}


def env(name: str, environ: Mapping[str, str] | None = None) -> str | None:
    """The value of a declared environment variable (empty counts as unset), else its default."""
    if name not in ENV_VARS:
        raise KeyError(f"environment variable {name} is not declared in "
                       "storage_schemas.core.settings.ENV_VARS (declare and document it)")
    source = os.environ if environ is None else environ
    value = source.get(name)
    return value if value else ENV_VARS[name][0]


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

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        # Sent to another process (a Dask worker, a flow-run process on another machine): the
        # endpoints are resolved where the settings arrive, so a worker whose environment
        # names its own S3 endpoint or tracking server (a container reaching MinIO by service
        # name) uses it instead of the sender's 127.0.0.1.
        return (_arrived, (self.data_root, self.mlflow_tracking_uri, self.mlflow_artifact_root,
                           self.s3_endpoint_url, dict(self.storage_options)))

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
        """A local path under the data root (media, models, checkpoints, reports).

        An object-store root's files live on the store; this process works on its own copy,
        `./data/<mirror_name>` (storage_schemas.files publishes and fetches them)."""
        if self.local_root:
            return Path(self.local_root).joinpath(*parts)
        return Path("data").resolve().joinpath(self.mirror_name, *parts)

    @property
    def mirror_name(self) -> str:
        """The folder of an object-store root's local copy: the same on every machine."""
        digest = hashlib.sha256(self.data_root.rstrip("/").encode()).hexdigest()[:12]
        return f"mirror-{digest}"

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None,
                 data_root: str | None = None) -> Settings:
        """Settings from the environment; `data_root` (a flow's parameter) wins over it."""
        endpoint = env("GESTUREBOT_S3_ENDPOINT_URL", environ) or env("AWS_ENDPOINT_URL", environ)
        options: dict[str, str] = {}
        if endpoint:
            options["endpoint_url"] = endpoint
        return cls(
            data_root=data_root or env("GESTUREBOT_DATA", environ) or "data",
            mlflow_tracking_uri=env("MLFLOW_TRACKING_URI", environ),
            mlflow_artifact_root=env("GESTUREBOT_MLFLOW_ARTIFACTS", environ),
            s3_endpoint_url=endpoint,
            storage_options=options,
        )


def _arrived(data_root: str, mlflow_tracking_uri: str | None, mlflow_artifact_root: str | None,
             s3_endpoint_url: str | None, storage_options: dict[str, str]) -> Settings:
    """`Settings` unpickled in this process: this environment's endpoints win (see __reduce__)."""
    endpoint = env("GESTUREBOT_S3_ENDPOINT_URL") or env("AWS_ENDPOINT_URL") or s3_endpoint_url
    options = dict(storage_options)
    if endpoint:
        options["endpoint_url"] = endpoint
    return Settings(data_root=data_root,
                    mlflow_tracking_uri=env("MLFLOW_TRACKING_URI") or mlflow_tracking_uri,
                    mlflow_artifact_root=env("GESTUREBOT_MLFLOW_ARTIFACTS") or mlflow_artifact_root,
                    s3_endpoint_url=endpoint, storage_options=options)
