"""The one cache contract of every stage task (docs/caching.md; docs/architecture.md rule 10).

A stage task's cache key is the digest of

1. its **config and parameters**: every parameter except `exclude`, frozen dataclasses field
   by field; the `Settings` (where the data root is) and the file parameters enter only
   through what they point at, never as absolute paths: every string is rewritten relative to
   the data root, so a data root copied elsewhere has the same keys;
2. the **content of exactly what it reads**: the sha256 of its file parameters (`files=`), the
   `storage_schemas.io.fingerprint` of the table partitions it reads (`tables=`, filtered on
   its parameters), and anything else a stage reads through a `reads=` function;
3. its **code**: a hash of every first-party module in the import closure of the task's own
   module, found by walking the `import` statements (`ast`) of our packages, never listed by
   hand, so editing `tasks/core/splits.py` reruns exactly the stages that import it;
4. the versions of the **third-party packages that change results** (mediapipe, resemblyzer,
   torch, gensim, numpy, ...) that the same closure imports.

The **record** is the task's persisted result. It names what the stage wrote: every
`storage_schemas.io.WriteResult` (table partition + its fingerprint) and every `FileOutput`
(a file under the data root + its sha256) found in the result, and any object with a
`stale_reason(settings)` method. On a lookup the outputs are compared with the data root as
it is now; a hit whose outputs are missing or different is a miss: the record is expired and
the stage reruns (and rewrites them).

Usage in a stage module (one line on the decorator; retries stay beside it):

    @task(name="normalize_poses", retries=2, retry_delay_seconds=[1, 10],
          retry_condition_fn=transient_only,
          **stage_cache(tables={"poses": ("show",)}))
    def normalize_poses(show: str, settings: Settings, config: NormalizeConfig) -> ...: ...

Content ids that live in tables (a word model's id, the normalisation statistics' id) use the
same code hash: `code_version(module_name)`.

Results are persisted in Prefect's result storage; the flows point it at
`storage_schemas.layout.prefect_results_dir(settings)` (flows/runtime.py), so cache records
live beside the data they describe: copying the data root copies its cache.
"""

from __future__ import annotations

import ast
import dataclasses
import datetime as dt
import enum
import hashlib
import json
import logging
import os
import re
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata
from pathlib import Path, PurePath
from typing import Any

from prefect.cache_policies import CachePolicy
from prefect.context import TaskRunContext

from storage_schemas import files, io, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings, env
from tasks.core.naming import stage_run_name

log = logging.getLogger(__name__)

_CHUNK = 1 << 20
# Hash of a file keyed by (path, size, mtime_ns): videos are hashed once per process, not on
# every task that names them.
_FILE_HASHES: dict[tuple[str, int, int], str] = {}

# Our packages live side by side in the project root (the folder holding `tasks/`); a module
# of one of them is first-party, and its source is part of the code hash.
PROJECT_ROOT = Path(__file__).resolve().parents[2]

# Third-party distributions whose version can change a stage's numbers (models, decoders,
# numerical kernels). A stage's key holds the versions of those its import closure imports;
# libraries that only move data (polars, pyarrow, prefect, deltalake) are left out so that
# upgrading them does not rebuild every table.
# Import name -> the distributions that may provide it (every installed one enters the key).
# Declared, not looked up with `importlib.metadata.packages_distributions()`: that reads the
# file list of every installed distribution (~0.7 s on each command's first cache check).
RESULT_CHANGING_DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "av": ("av",), "cv2": ("opencv-python-headless", "opencv-python", "opencv-contrib-python",
                           "opencv-contrib-python-headless"),
    "espeakng_loader": ("espeakng-loader",), "faster_whisper": ("faster-whisper",),
    "gensim": ("gensim",), "librosa": ("librosa",), "mediapipe": ("mediapipe",),
    "numpy": ("numpy",), "PIL": ("pillow",), "resemblyzer": ("Resemblyzer",),
    "scipy": ("scipy",), "silero_vad": ("silero-vad",), "sklearn": ("scikit-learn",),
    "torch": ("torch",), "webrtcvad": ("webrtcvad-wheels", "webrtcvad"),
}
RESULT_CHANGING = frozenset(RESULT_CHANGING_DISTRIBUTIONS)

# Dataclass field metadata: `field(metadata={CACHE_KEY_FIELD: False})` leaves it out of keys.
CACHE_KEY_FIELD = "cache_key"

# An expired record reads as absent to Prefect (ResultStore.exists checks the expiration).
_EXPIRED = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)


# --------------------------------------------------------------------------- file content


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


@dataclass(frozen=True)
class FileOutput:
    """A file a stage wrote under the data root: its path relative to the root and sha256."""

    path: str
    sha256: str

    @classmethod
    def of(cls, settings: Settings, path: str | os.PathLike[str]) -> FileOutput:
        """The record of a file the stage just wrote (published to an object-store root)."""
        stored = layout.relative_to_root(settings, str(path))
        assert stored is not None
        files.publish(settings, path)
        return cls(stored, file_sha256(path))

    def local(self, settings: Settings) -> str:
        """The file's path under `settings`' data root."""
        resolved = layout.resolve_stored(settings, self.path)
        assert resolved is not None
        return resolved

    def stale_reason(self, settings: Settings) -> str | None:
        path = Path(self.local(settings))
        if not path.is_file():
            return f"output file {self.path} is missing"
        if file_sha256(path) != self.sha256:
            return f"output file {self.path} changed since the stage wrote it"
        return None


# --------------------------------------------------------------------------- parameters


def canonical(value: Any) -> Any:
    """A JSON-able, order-stable form of a task input (dataclasses field by field)."""
    if isinstance(value, Settings):
        # Where the data lives is not what the stage computes: the root itself stays out of
        # the key (records live under the root), the other locations relative to it.
        return {"__type__": "Settings", "mlflow_tracking_uri": value.mlflow_tracking_uri,
                "mlflow_artifact_root": value.mlflow_artifact_root}
    if isinstance(value, io.WriteResult):
        # An upstream stage's output enters by content: the table version it was committed at
        # moves with every other partition's writes and would rerun everything downstream.
        return {"__type__": "WriteResult", "table": value.table,
                "partition": canonical(value.partition), "fingerprint": value.fingerprint}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        # A field marked `field(metadata={"cache_key": False})` says where an output lives,
        # not what it is (a word model's folder: its id already names its content); it stays
        # out of the key, so a record from a data root that was copied or moved still hits.
        fields = {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)
                  if f.metadata.get(CACHE_KEY_FIELD, True)}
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


def _relative(obj: Any, roots: Sequence[str | re.Pattern[str]]) -> Any:
    """`obj` with every occurrence of a data root in a string replaced by a placeholder."""
    if isinstance(obj, str):
        for root in roots:
            obj = (root.sub("<data root>", obj) if isinstance(root, re.Pattern)
                   else obj.replace(root, "<data root>"))
        return obj
    if isinstance(obj, dict):
        return {k: _relative(v, roots) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_relative(v, roots) for v in obj]
    return obj


def _root_spellings(settings: Settings | None) -> list[str | re.Pattern[str]]:
    if settings is None:
        return []
    spellings = {settings.data_root}
    if settings.local_root:
        spellings |= {settings.local_root, str(Path(settings.local_root).resolve()),
                      Path(settings.local_root).resolve().as_uri()}
    ordered: list[str | re.Pattern[str]] = sorted(spellings, key=len, reverse=True)
    if settings.local_root is None:
        # An object-store root: any machine's local copy of it (storage_schemas.files) is the
        # root too, wherever that machine keeps it.
        ordered.insert(0, re.compile(r"[^\s\"']*/" + re.escape(settings.mirror_name)))
    return ordered


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


# --------------------------------------------------------------------------- code


def _module_file(name: str) -> Path | None:
    """The source file of first-party module `name`, or None (third-party, or not a module)."""
    parts = name.split(".")
    base = PROJECT_ROOT.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _is_first_party(top: str) -> bool:
    return (PROJECT_ROOT / top / "__init__.py").is_file()


def read_source(path: Path) -> bytes:
    """The bytes of one of our source files (tests replace this to simulate an edit)."""
    return path.read_bytes()


# "<module>:<sha256 of its source>" -> what it imports. Parsing every module of a closure
# (`ast.parse`) was ~1.5 s of CPU in each command's cache checks, so the answers persist in
# $GESTUREBOT_CACHE/code-imports.json: a source is parsed once per content, on any machine
# that has the file (an edited source has another digest; the memo is only a shortcut).
_IMPORTS: dict[str, list[str]] = {}
_IMPORTS_STATE = {"loaded": False, "dirty": False}
IMPORTS_MEMO_MAX = 4000  # entries kept (old digests of edited modules are dropped first)


def _imports_memo_path() -> Path:
    return Path(env("GESTUREBOT_CACHE") or "~/.cache/gesturebot").expanduser() / \
        "code-imports.json"


def _load_imports_memo() -> None:
    if _IMPORTS_STATE["loaded"]:
        return
    _IMPORTS_STATE["loaded"] = True
    try:
        stored = json.loads(_imports_memo_path().read_text())
    except (OSError, ValueError):
        return  # absent or unreadable: parse, and write a fresh one
    if isinstance(stored, dict):
        _IMPORTS.update({k: v for k, v in stored.items() if isinstance(v, list)})


def _save_imports_memo() -> None:
    """Write the memo back when this process parsed anything new (atomic; best effort)."""
    if not _IMPORTS_STATE["dirty"]:
        return
    _IMPORTS_STATE["dirty"] = False
    path = _imports_memo_path()
    kept = dict(list(_IMPORTS.items())[-IMPORTS_MEMO_MAX:])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        temp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        temp.write_text(json.dumps(kept))
        temp.replace(path)
    except OSError as exc:  # a read-only home only costs the next command the parsing
        log.debug("cache: could not write %s: %s", path, exc)


def _imports_of(name: str, path: Path) -> frozenset[str]:
    """Every module name `name`'s source imports (anywhere in it, lazy imports included).

    `from pkg import a, b` where a and b are submodules uses a and b, not what pkg/__init__.py
    imports for its own users: pkg then counts as a parent (its source only, see below).
    """
    source = read_source(path)
    memo = f"{name}:{hashlib.sha256(source).hexdigest()}"
    _load_imports_memo()
    if memo not in _IMPORTS:
        _IMPORTS[memo] = sorted(_parse_imports(name, path, source))
        _IMPORTS_STATE["dirty"] = True
    return frozenset(_IMPORTS[memo])


def _parse_imports(name: str, path: Path, source: bytes) -> frozenset[str]:
    tree = ast.parse(source, filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            submodules = [f"{base}.{alias.name}" for alias in node.names]
            found.update(submodules)
            if not all(_module_file(m) is not None for m in submodules):
                found.add(base)  # an attribute of `base` is imported: base itself is used
    return frozenset(n for n in found if n)


_CLOSURE_LOCK = threading.Lock()


@dataclass(frozen=True)
class CodeClosure:
    """The first-party modules a module imports, transitively, and the third-party tops."""

    modules: tuple[str, ...]
    third_party: tuple[str, ...]


def import_closure(module_name: str) -> CodeClosure:
    """Walk the imports of `module_name` through our packages (parents included)."""
    with _CLOSURE_LOCK:
        return _import_closure(module_name)


@cache
def _import_closure(module_name: str) -> CodeClosure:
    seen: dict[str, Path] = {}
    parents: set[str] = set()
    third: set[str] = set()
    todo = [module_name]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        top = name.partition(".")[0]
        if not _is_first_party(top):
            if top not in sys.stdlib_module_names and top != "__future__":
                third.add(top)
            continue
        path = _module_file(name)
        if path is None:  # `from pkg import attribute`: not a module
            continue
        seen[name] = path
        # Importing a.b.c runs a/__init__.py and a/b/__init__.py first: their source is part of
        # the code, but what they import for their own users is not (a package's __init__ that
        # re-exports every stage would otherwise put the whole package in every closure).
        parts = name.split(".")
        parents.update(".".join(parts[:i]) for i in range(1, len(parts)))
        todo.extend(_imports_of(name, path))
    if not seen:
        raise ConfigError(f"cache key: {module_name} is not a module of this project "
                          f"(looked under {PROJECT_ROOT})")
    modules = set(seen) | {p for p in parents if _module_file(p) is not None}
    _save_imports_memo()
    return CodeClosure(tuple(sorted(modules)), tuple(sorted(third)))


def package_versions(tops: Sequence[str]) -> dict[str, str]:
    """Versions of the result-changing distributions providing import names `tops`."""
    return dict(_package_versions(tuple(sorted(set(tops) & RESULT_CHANGING))))


@cache  # installed versions do not change under a running process
def _package_versions(tops: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    versions = {}
    for top in tops:
        candidates = RESULT_CHANGING_DISTRIBUTIONS[top]
        for dist in candidates:
            try:
                versions[dist] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                continue
        if not any(dist in versions for dist in candidates):
            versions[candidates[0]] = "not installed"
    return tuple(sorted(versions.items()))


def code_fingerprint(module_name: str) -> dict[str, Any]:
    """What the code part of a key is made of: module -> source sha256, package -> version."""
    closure = import_closure(module_name)
    sources = {m: hashlib.sha256(read_source(_module_file(m))).hexdigest()  # type: ignore[arg-type]
               for m in closure.modules}
    return {"modules": sources, "packages": package_versions(closure.third_party)}


def code_version(module_name: str) -> str:
    """16 hex digits naming the code of `module_name` and everything it imports."""
    return _digest(code_fingerprint(module_name))[:16]


# --------------------------------------------------------------------------- outputs


def recorded_outputs(value: Any) -> Iterator[Any]:
    """Every output record inside a task result: WriteResults, FileOutputs, `stale_reason`s."""
    if isinstance(value, io.WriteResult | FileOutput):
        yield value
        return
    if hasattr(value, "stale_reason") and not isinstance(value, type):
        yield value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            yield from recorded_outputs(getattr(value, f.name))
    elif isinstance(value, Mapping):
        for v in value.values():
            yield from recorded_outputs(v)
    elif isinstance(value, list | tuple | set | frozenset):
        for v in value:
            yield from recorded_outputs(v)


def stale_reason(value: Any, settings: Settings) -> str | None:
    """Why a recorded result no longer describes the data root (None: it still does)."""
    writes: dict[str, list[io.WriteResult]] = {}
    for output in recorded_outputs(value):
        if isinstance(output, io.WriteResult):
            writes.setdefault(output.table, []).append(output)
        else:
            reason = output.stale_reason(settings)
            if reason:
                return reason
    for table, written in sorted(writes.items()):  # one log read per table
        now = io.fingerprints(table, settings, [w.partition_values for w in written])
        for output, current in zip(written, now, strict=True):
            if current != output.fingerprint:
                return (f"{output.where()} is missing" if current == io.empty_fingerprint(
                    table) else f"{output.where()} changed since the stage wrote it")
    return None


# --------------------------------------------------------------------------- the policy


Reader = Callable[[Mapping[str, Any]], Any]


@dataclass
class StageCache(CachePolicy):
    """The stage cache contract (module docstring): inputs + content read + code + packages."""

    files: tuple[str, ...] = ()
    tables: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    reads: tuple[Reader, ...] = ()
    exclude: tuple[str, ...] = ()
    settings_param: str = "settings"

    def key_payload(self, module_name: str, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """What the key is the digest of (no absolute path in it)."""
        settings = inputs.get(self.settings_param)
        if self.tables and not isinstance(settings, Settings):
            raise ConfigError(f"cache key: tables={dict(self.tables)} needs the task's Settings "
                              f"in a parameter named {self.settings_param!r}")
        skip = {*self.exclude, *self.files}
        payload: dict[str, Any] = {
            "module": module_name,
            "inputs": {k: canonical(v) for k, v in inputs.items() if k not in skip},
            "files": {name: self._file_hashes(inputs, name) for name in self.files},
            "tables": {table: io.fingerprint(table, settings, **self._equals(inputs, table, by))
                       for table, by in sorted(self.tables.items())},
            "reads": {reader.__name__: canonical(reader(inputs)) for reader in self.reads},
            "code": code_fingerprint(module_name),
        }
        return _relative(payload, _root_spellings(settings if isinstance(settings, Settings)
                                                  else None))

    def _file_hashes(self, inputs: Mapping[str, Any], name: str) -> Any:
        if name not in inputs:
            raise ConfigError(f"cache key: files={self.files} names a parameter {name!r} that "
                              "the task does not have")
        value = inputs[name]
        if value is None:
            return None
        if isinstance(value, FileOutput):
            return value.sha256
        settings = inputs.get(self.settings_param)

        def local(path: str | os.PathLike[str]) -> str | os.PathLike[str]:
            # A file another machine wrote under an object-store root: this machine's copy.
            return files.local(settings, path) if isinstance(settings, Settings) else path

        if isinstance(value, str | os.PathLike):
            return file_sha256(local(value))
        return [file_sha256(local(v)) for v in value]

    @staticmethod
    def _equals(inputs: Mapping[str, Any], table: str, by: Sequence[str]) -> dict[str, str]:
        missing = [p for p in by if p not in inputs]
        if missing:
            raise ConfigError(f"cache key: table {table!r} is filtered on {missing}, which are "
                              "not parameters of the task")
        return {p: str(inputs[p]) for p in by}

    def compute_key(self, task_ctx: TaskRunContext, inputs: dict[str, Any],
                    flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        module_name = task_ctx.task.fn.__module__
        key = _digest(self.key_payload(module_name, inputs or {}))
        settings = (inputs or {}).get(self.settings_param)
        if isinstance(settings, Settings):
            expire_if_stale(key, settings, task_ctx)
        return key


def expire_if_stale(key: str, settings: Settings, task_ctx: TaskRunContext | None) -> bool:
    """Expire the record under `key` when its outputs are gone or changed; True if expired."""
    from prefect.results import get_result_store

    store = (task_ctx.result_store if task_ctx is not None and task_ctx.result_store
             else get_result_store())
    if not store.exists(key):
        return False
    try:
        value = store.read(key).result
    except Exception as exc:  # an unreadable record is no record
        reason = f"its record cannot be read ({type(exc).__name__})"
    else:
        reason = stale_reason(value, settings)
    if reason is None:
        return False
    name = task_ctx.task.name if task_ctx is not None else "stage"
    _logger().warning("%s: cached result discarded, %s; rerunning", name, reason)
    store.write(obj=None, key=key, expiration=_EXPIRED)
    return True


def _logger() -> Any:
    from prefect.exceptions import MissingContextError
    from prefect.logging import get_run_logger

    try:
        return get_run_logger()
    except MissingContextError:
        return log


def stage_cache_policy(
    *,
    files: Sequence[str] = (),
    tables: Mapping[str, Sequence[str]] | None = None,
    reads: Sequence[Reader] = (),
    exclude: Sequence[str] = (),
    settings_param: str = "settings",
) -> StageCache:
    """The cache policy of a stage task (module docstring)."""
    return StageCache(files=tuple(files),
                      tables={name: tuple(by) for name, by in (tables or {}).items()},
                      reads=tuple(reads), exclude=tuple(exclude), settings_param=settings_param)


def stage_cache(**kwargs: Any) -> dict[str, Any]:
    """Decorator options for a stage task: `@task(**stage_cache(tables=...))` (module doc).

    Also names each run after its show/video/model (`estimate_poses[synth/synth-0-e000]`).
    """
    return {"cache_policy": stage_cache_policy(**kwargs), "persist_result": True,
            "task_run_name": stage_run_name}
