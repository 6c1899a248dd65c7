"""Cache policies for stage tasks: a task's key is its input content + its config + its code.

docs/architecture.md rule 10: a rerun with the same inputs and code is a cache hit; a changed
input, config
or code recomputes exactly what depends on it. Prefect's stock `INPUTS + TASK_SOURCE` falls short
here in three ways, which these policies fix:

- a path parameter hashes as its *name*, not its content  -> `FileContent` hashes the file;
- a stage that reads a table by (show, video_id) has no input that changes when the table
  changes                                                  -> `TableContent` adds
  `storage_schemas.io.fingerprint` of the partitions it reads;
- `TASK_SOURCE` covers the decorated function only, not the pure functions it calls
                                                           -> `CodeVersion` hashes the source of
  the whole stage module (plus any modules named in `code`).

Usage in a stage module (one line on the decorator; retries stay beside it):

    from tasks.core.caching import stage_cache

    @task(name="normalize_poses", retries=2, retry_delay_seconds=[1, 10],
          **stage_cache(tables={"poses": ("show", "video_id")}))
    def normalize_poses_task(show: str, video_id: str, config: NormalizeConfig,
                             settings: Settings) -> io.WriteResult: ...

- every parameter is part of the key (configs and `Settings` are frozen dataclasses: hashed
  field by field); name throw-away parameters in `exclude` (e.g. a progress flag);
- `files=("media_path",)`: those parameters are paths (str/Path, a list of them, or None) whose
  *content* (sha256) enters the key;
- `tables={"poses": ("show", "video_id")}`: the task reads table `poses` filtered on the
  parameters `show` and `video_id` (parameter names = column names); the key includes the
  fingerprint of exactly those partitions. The `Settings` is found in the parameter named
  `settings_param` ("settings").
- `code=("models.seq2seq",)`: further modules whose source is part of the code version.

Passing a `storage_schemas.io.WriteResult` from one task to the next needs nothing extra: its
`sha256` is an input, so a changed upstream partition changes the downstream key.

Results are persisted (`persist_result=True`) in Prefect's result storage; the flows point it at
`storage_schemas.layout.prefect_results_dir(settings)` (flows/runtime.py), so cache records
live beside the data they describe and survive server restarts.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import importlib
import inspect
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

from prefect.cache_policies import CachePolicy
from prefect.context import TaskRunContext

from storage_schemas.core.errors import ConfigError, InputError
from tasks.core.naming import stage_run_name

_CHUNK = 1 << 20
# Hash of a file keyed by (path, size, mtime_ns): videos are hashed once per process, not on
# every task that names them.
_FILE_HASHES: dict[tuple[str, int, int], str] = {}


def file_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of a local file's bytes (memoised on path, size and mtime)."""
    resolved = Path(path)
    try:
        stat = resolved.stat()
    except FileNotFoundError:
        raise InputError(
            f"cache key: input file {resolved} does not exist; check the path the previous "
            "stage returned or rerun it"
        ) from None
    memo = (str(resolved.resolve()), stat.st_size, stat.st_mtime_ns)
    if memo not in _FILE_HASHES:
        digest = hashlib.sha256()
        with resolved.open("rb") as handle:
            while chunk := handle.read(_CHUNK):
                digest.update(chunk)
        _FILE_HASHES[memo] = digest.hexdigest()
    return _FILE_HASHES[memo]


def canonical(value: Any) -> Any:
    """A JSON-able, order-stable form of a task input (dataclasses field by field)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
        return {"__type__": f"{type(value).__module__}.{type(value).__qualname__}", **fields}
    if isinstance(value, enum.Enum):
        return f"{type(value).__qualname__}.{value.name}"
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    if isinstance(value, set | frozenset):
        return sorted((canonical(v) for v in value), key=repr)
    if value is None or isinstance(value, str | int | float | bool):
        return value
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return {"__array__": value.tolist()}
    raise ConfigError(
        f"cache key: cannot hash a task input of type {type(value).__name__}; pass plain values, "
        "frozen dataclasses or paths, or list the parameter in `exclude`"
    )


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


@dataclass
class AllInputs(CachePolicy):
    """Every parameter except `exclude`, dataclasses hashed field by field."""

    exclude: tuple[str, ...] = ()

    def compute_key(self, task_ctx: TaskRunContext, inputs: dict[str, Any],
                    flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        kept = {k: canonical(v) for k, v in (inputs or {}).items() if k not in self.exclude}
        return _digest(kept)


@dataclass
class FileContent(CachePolicy):
    """sha256 of the files named by the given parameters (a path, a list of paths, or None)."""

    params: tuple[str, ...] = ()

    def compute_key(self, task_ctx: TaskRunContext, inputs: dict[str, Any],
                    flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        hashes: dict[str, Any] = {}
        for name in self.params:
            if name not in inputs:
                raise ConfigError(f"cache key: files={self.params} names a parameter {name!r} "
                                  "that the task does not have")
            value = inputs[name]
            if value is None:
                hashes[name] = None
            elif isinstance(value, str | os.PathLike):
                hashes[name] = file_sha256(value)
            else:
                hashes[name] = [file_sha256(v) for v in value]
        return _digest(hashes)


@dataclass
class TableContent(CachePolicy):
    """`io.fingerprint` of the table partitions the task reads (filters taken from parameters)."""

    tables: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    settings_param: str = "settings"

    def compute_key(self, task_ctx: TaskRunContext, inputs: dict[str, Any],
                    flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        from storage_schemas import (
            io,  # storage_schemas imports storage_schemas.core.settings: avoid a cycle
        )

        settings = inputs.get(self.settings_param)
        if settings is None:
            raise ConfigError(f"cache key: tables={dict(self.tables)} needs the task's Settings in "
                              f"a parameter named {self.settings_param!r}")
        prints = {}
        for table, by in sorted(self.tables.items()):
            missing = [p for p in by if p not in inputs]
            if missing:
                raise ConfigError(f"cache key: table {table!r} is filtered on {missing}, which "
                                  "are not parameters of the task")
            equals = {p: str(inputs[p]) for p in by}
            prints[table] = io.fingerprint(table, settings, **equals)
        return _digest(prints)


def _module_source_hash(module_name: str) -> str:
    module = importlib.import_module(module_name)
    source = inspect.getsourcefile(module)
    if source is None:
        raise ConfigError(f"cache key: module {module_name} has no source file to version")
    return hashlib.sha256(Path(source).read_bytes()).hexdigest()


@dataclass
class CodeVersion(CachePolicy):
    """Source of the task's own module plus `modules`: editing a stage's helpers recomputes it."""

    modules: tuple[str, ...] = ()

    def compute_key(self, task_ctx: TaskRunContext, inputs: dict[str, Any],
                    flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        own = task_ctx.task.fn.__module__ if task_ctx else None
        names = sorted({*(m for m in [own] if m), *self.modules})
        return _digest({name: _module_source_hash(name) for name in names})


def stage_cache_policy(
    *,
    files: Sequence[str] = (),
    tables: Mapping[str, Sequence[str]] | None = None,
    code: Sequence[str] = (),
    exclude: Sequence[str] = (),
    settings_param: str = "settings",
) -> CachePolicy:
    """The cache policy of a stage task: inputs + file content + table content + code."""
    policy: CachePolicy = AllInputs(exclude=tuple(exclude)) + CodeVersion(modules=tuple(code))
    if files:
        policy = policy + FileContent(params=tuple(files))
    if tables:
        policy = policy + TableContent(
            tables={name: tuple(by) for name, by in tables.items()}, settings_param=settings_param
        )
    return policy


def stage_cache(**kwargs: Any) -> dict[str, Any]:
    """Decorator options for a stage task: `@task(**stage_cache(tables=...))` (see module doc).

    Also names each run after its show/video/model (`estimate_poses[synth/synth-0-e000]`).
    """
    return {"cache_policy": stage_cache_policy(**kwargs), "persist_result": True,
            "task_run_name": stage_run_name}
