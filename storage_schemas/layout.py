"""The data-root layout: every path template lives here and nowhere else.

```
<data root>/
  tables/<table>/show=<show>/video_id=<video_id>/data.parquet   (hive partitions)
  media/<show>/<video_id>/...                                   (downloads, decoded audio)
  synth/<show>/<episode>/...                                    (generated Synth Show)
  models/...                                                    (word vectors, pose bundle)
  checkpoints/<run>/...                                         (training checkpoints)
  prefect-results/                                              (persisted task results)
  mlflow.db, mlruns/                                            (embedded MLflow)
```
"""

from __future__ import annotations

import re
from collections.abc import Mapping

from pyarrow import fs as pafs

from storage_schemas.core.errors import InvalidIdError
from storage_schemas.core.settings import Settings

TABLES_DIR = "tables"
MEDIA_DIR = "media"
SYNTH_DIR = "synth"
MODELS_DIR = "models"
CHECKPOINTS_DIR = "checkpoints"
PREFECT_RESULTS_DIR = "prefect-results"
WORD_VECTORS_DIR = "word2vec"  # under MODELS_DIR, and the MLflow artifact folder of a word model
SYNTHESIS_DIR = "synthesis"  # `gesturebot synthesize` outputs, one folder per name
PARTITION_FILE = "data.parquet"
TEMP_PREFIX = ".tmp-"

# Safe path component: letters, digits, '.', '_', '-', not starting with '.' ('..', hidden
# files) and at most 128 characters. YouTube ids ([A-Za-z0-9_-]{11}) fit.
_ID_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}")


def validate_id(value: object, what: str = "id") -> str:
    """Return `value` if it is safe as one path component, else raise InvalidIdError."""
    text = str(value)
    if not _ID_RE.fullmatch(text) or text in {".", ".."}:
        raise InvalidIdError(
            f"{what} {text!r} cannot be used as a path component: use letters, digits, '.', '_' "
            "and '-' only (no '/', '..', spaces or control characters), at most 128 characters"
        )
    return text


def filesystem(settings: Settings) -> tuple[pafs.FileSystem, str]:
    """The pyarrow filesystem holding the data root and the root path inside it."""
    root = settings.data_root
    if settings.local_root is not None:
        return pafs.LocalFileSystem(), settings.local_root
    if root.startswith("s3://"):
        kwargs = {}
        if settings.s3_endpoint_url:
            scheme, _, host = settings.s3_endpoint_url.partition("://")
            kwargs = {"endpoint_override": host or scheme, "scheme": scheme if host else "https"}
        return pafs.S3FileSystem(**kwargs), root.removeprefix("s3://").rstrip("/")
    filesystem_, path = pafs.FileSystem.from_uri(root)
    return filesystem_, path.rstrip("/")


def table_path(root: str, table: str) -> str:
    return f"{root}/{TABLES_DIR}/{validate_id(table, 'table name')}"


def partition_path(root: str, table: str, partition: Mapping[str, object]) -> str:
    parts = [f"{key}={validate_id(value, key)}" for key, value in partition.items()]
    return "/".join([table_path(root, table), *parts])


def table_uri(settings: Settings, table: str) -> str:
    """The table folder as a URI/path polars can scan."""
    if settings.local_root is not None:
        return table_path(settings.local_root, table)
    return table_path(settings.data_root.rstrip("/"), table)


def media_dir(settings: Settings, show: str, video_id: str) -> str:
    return str(
        settings.local_path(MEDIA_DIR, validate_id(show, "show"), validate_id(video_id, "video_id"))
    )


def synth_dir(settings: Settings, show: str) -> str:
    return str(settings.local_path(SYNTH_DIR, validate_id(show, "show")))


def models_dir(settings: Settings, *parts: str) -> str:
    return str(settings.local_path(MODELS_DIR, *(validate_id(p, "model path") for p in parts)))


def checkpoints_dir(settings: Settings, run: str) -> str:
    return str(settings.local_path(CHECKPOINTS_DIR, validate_id(run, "run")))


def prefect_results_dir(settings: Settings) -> str:
    return str(settings.local_path(PREFECT_RESULTS_DIR))
