"""The one writer and reader of every table: Delta Lake tables through `deltalake` (delta-rs).

Each table is one Delta table, ``<data root>/tables/<table>/``, partitioned by its declared
`partition_by` columns (hive folders). Why Delta (docs/caching.md, README "Data root"): a write
is a commit to the table's transaction log, so

* replacing one video's partition is ONE atomic commit (a predicate overwrite: the old files
  are removed and the new ones added in the same log entry); a crash or `kill -9` mid-write
  leaves the previous version, and a rerun never duplicates rows;
* readers read a committed snapshot (a table version): the files a version names are never
  modified, so a read during a rewrite sees the version before or after it, never a half;
* concurrent writers are safe: delta-rs commits with put-if-absent (a local rename that never
  replaces, S3 conditional put) and resolves or retries conflicting commits;
* every table has versions: `WriteResult.version` and `table_version` give lineage, and
  `scan(..., version=n)` reads the table as it was.

`write_partition` casts rows to the declared schema (a mismatch names the table, the column
and sample rows), checks every declared invariant, and replaces the partition. Rewriting a
partition with exactly the rows it already holds commits nothing: the partition's fingerprint
(and every cache key built on it) stays the same.

`fingerprint` hashes the data files of the partitions asked for, as the log names them (paths
relative to the table, sizes): no data is read, and a copied data root has the same
fingerprints. A changed partition always gets new files, so a new fingerprint.

`scan` returns a polars LazyFrame of the current (or a given) version with the declared
column types; filters on partition columns skip the other partitions' files.
"""

from __future__ import annotations

import hashlib
import logging
import random
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from storage_schemas import get_table, layout
from storage_schemas.core.errors import InvariantError, SchemaError, StorageError
from storage_schemas.core.settings import Settings
from storage_schemas.table import SAMPLE_ROWS, TableSpec

log = logging.getLogger(__name__)

Rows = pa.Table | pl.DataFrame | list[dict[str, Any]]

# Commits that lose a race to another writer are retried (delta-rs retries some conflicts
# itself; a conflicting replace of the same partition, or two writers creating a table at
# once, come back here).
COMMIT_ATTEMPTS = 8
EMPTY_FINGERPRINT_OF = "no files"


@dataclass(frozen=True)
class WriteResult:
    """What a write committed: the partition, its rows, the table version and fingerprint.

    `version` is the table version holding this partition's content (the new commit, or the
    earlier one when the rows were already there). `fingerprint` is `fingerprint(...)` of the
    partition right after the write: the cache contract compares it with the table later to
    tell whether the output is still the one this write made (tasks/core/caching.py).
    """

    table: str
    partition: tuple[tuple[str, str], ...]
    rows: int
    version: int
    fingerprint: str
    committed: bool = True  # False: the partition already held exactly these rows

    @property
    def partition_values(self) -> dict[str, str]:
        return dict(self.partition)

    def where(self) -> str:
        """`table[key=value, ...]`, for messages."""
        inside = ", ".join(f"{k}={v}" for k, v in self.partition)
        return f"{self.table}[{inside}]"


# --------------------------------------------------------------------------- conforming rows


def _spec(table: str | TableSpec) -> TableSpec:
    return get_table(table) if isinstance(table, str) else table


def _as_arrow(table: TableSpec, rows: Rows) -> pa.Table:
    if isinstance(rows, pa.Table):
        return rows
    if isinstance(rows, pl.DataFrame):
        return rows.to_arrow()
    if isinstance(rows, list):
        if not rows:
            return table.file_schema.empty_table()
        names = list(dict.fromkeys(k for row in rows for k in row))
        return pa.table({n: _column_array(table, n, [row.get(n) for row in rows])
                         for n in names})
    raise SchemaError(f"table {table.name}: cannot write rows of type {type(rows).__name__}")


_CONVERSION_ERRORS = (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError, TypeError,
                      OverflowError)


def _column_array(table: TableSpec, name: str, values: list[Any]) -> pa.Array:
    """One column of row dicts as Arrow; values of mixed or wrong types are a SchemaError
    naming the table, the column, the declared type and the offending rows."""
    try:
        if _declared_nested(table, name):
            return pa.array(values, type=table.column(name).type)
        return pa.array(values, from_pandas=False)
    except _CONVERSION_ERRORS as exc:
        try:
            declared: pa.DataType | None = table.column(name).type
        except KeyError:
            declared = None
        bad = []
        for i, value in enumerate(values):
            try:
                pa.array([value], type=declared) if declared is not None else pa.array([value])
            except _CONVERSION_ERRORS:
                bad.append({"row": i, "value": value, "type": type(value).__name__})
                if len(bad) >= SAMPLE_ROWS:
                    break
        kinds = sorted({type(v).__name__ for v in values if v is not None})
        raise SchemaError(
            f"table {table.name}: column {name!r} holds values of types {kinds}, not all "
            f"{declared if declared is not None else 'one type'}: {exc}; offending rows: "
            f"{bad}; fix the stage that builds these rows") from None


def _declared_nested(table: TableSpec, name: str) -> bool:
    try:
        return pa.types.is_nested(table.column(name).type)
    except KeyError:
        return False


def _offending_sample(column: pa.ChunkedArray, target: pa.DataType) -> list[Any]:
    bad = []
    for i, value in enumerate(column.to_pylist()):
        try:
            pa.array([value]).cast(target, safe=True) if not pa.types.is_nested(target) else \
                pa.array([value], type=target)
        except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError, TypeError):
            bad.append({"row": i, "value": value if not isinstance(value, list) else
                        f"list of {len(value)}"})
            if len(bad) >= SAMPLE_ROWS:
                break
    return bad


def conform(table: TableSpec, rows: Rows, partition: Mapping[str, str]) -> pa.Table:
    """Cast `rows` to the table's file schema; partition columns must match `partition`."""
    data = _as_arrow(table, rows)
    for key, value in partition.items():
        if key in data.column_names:
            values = pc.unique(data.column(key).cast(pa.string())).to_pylist()
            if values and values != [value]:
                raise SchemaError(
                    f"table {table.name}: column {key!r} holds {values[:SAMPLE_ROWS]} but the "
                    f"partition being written is {key}={value!r}"
                )
            data = data.drop_columns([key])
    expected = table.file_schema
    missing = [n for n in expected.names if n not in data.column_names]
    extra = [n for n in data.column_names if n not in expected.names]
    if missing or extra:
        raise SchemaError(
            f"table {table.name}: missing columns {missing}, undeclared columns {extra}; "
            "declare new columns in storage_schemas/ or fix the stage"
        )
    arrays = []
    for field in expected:
        column = data.column(field.name)
        if column.type != field.type:
            try:
                column = column.cast(field.type, safe=True)
            except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError) as exc:
                sample = _offending_sample(column, field.type)
                raise SchemaError(
                    f"table {table.name}: column {field.name!r} ({column.type}) does not cast to "
                    f"{field.type}: {exc}; offending rows: {sample}"
                ) from None
        arrays.append(column)
    return pa.Table.from_arrays(arrays, schema=expected)


def check_invariants(table: TableSpec, data: pa.Table, partition: Mapping[str, str]) -> None:
    """Raise InvariantError naming every broken invariant with sample rows."""
    df = pl.from_arrow(data)
    assert isinstance(df, pl.DataFrame)
    for key, value in partition.items():
        df = df.with_columns(pl.lit(value).alias(key))
    problems = []
    for invariant in table.invariants:
        bad = invariant.violations(df)
        if bad.height:
            cols = [c for c in invariant.columns if c in bad.columns] or bad.columns[:4]
            sample = bad.select(cols).head(SAMPLE_ROWS).to_dicts()
            problems.append(f"{invariant.description} ({bad.height} rows, e.g. {sample})")
    if problems:
        raise InvariantError(f"table {table.name}: " + "; ".join(problems))


# --------------------------------------------------------------------------- the Delta tables


def storage_options(settings: Settings) -> dict[str, str] | None:
    """object_store options for delta-rs and polars (None for a local data root)."""
    if settings.local_root is not None:
        return None
    options: dict[str, str] = {}
    if settings.s3_endpoint_url:
        options.setdefault("aws_endpoint_url", settings.s3_endpoint_url)
        if settings.s3_endpoint_url.startswith("http://"):
            options.setdefault("aws_allow_http", "true")
    return options or None


def _table_uri(settings: Settings, spec: TableSpec) -> str:
    return layout.table_uri(settings, spec.name)


# One DeltaTable per table and thread, brought up to date before each use (a log listing,
# ~0.2 ms) instead of replaying the log on every read (~3 ms). Only for local roots, where the
# table's first commit file tells a table that was removed and created again (rm -rf tables,
# then a rebuild) from the one cached: `update_incremental` alone would keep the old table's
# files, since it only looks for versions after the cached one.
_OPEN = threading.local()


def _first_commit(uri: str) -> tuple[int, int] | None:
    """(mtime_ns, size) of the table's version-0 commit file, or None when it is not there."""
    try:
        stat = (Path(uri) / "_delta_log" / f"{0:020d}.json").stat()
    except OSError:
        return None
    return stat.st_mtime_ns, stat.st_size


def _open(settings: Settings, spec: TableSpec, version: int | None = None) -> Any:
    """The table's DeltaTable at `version` (latest when None), or None if it does not exist."""
    from deltalake import DeltaTable
    from deltalake.exceptions import TableNotFoundError

    uri = _table_uri(settings, spec)
    cacheable = version is None and settings.local_root is not None
    cache: dict[str, tuple[Any, tuple[int, int] | None]] = _OPEN.__dict__.setdefault("tables", {})
    if cacheable and uri in cache:
        delta, first = cache[uri]
        try:
            if first is not None and _first_commit(uri) == first:
                delta.update_incremental()
                return delta
        except Exception:  # the table was removed or replaced under us: open it afresh
            pass
        del cache[uri]
    try:
        delta = DeltaTable(uri, version=version, storage_options=storage_options(settings))
    except TableNotFoundError:
        if version is not None:
            raise StorageError(f"table {spec.name} has no version {version} under "
                               f"{settings.data_root}") from None
        return None
    if cacheable:
        cache[uri] = (delta, _first_commit(uri))
    return delta


def _predicate(partition: Mapping[str, str]) -> str:
    # Values passed layout.validate_id: letters, digits, '.', '_', '-' only (no quotes).
    return " AND ".join(f"{key} = '{value}'" for key, value in partition.items())


def _partition_values(spec: TableSpec, partition: Mapping[str, str]) -> dict[str, str]:
    if tuple(partition) != spec.partition_by:
        raise SchemaError(
            f"table {spec.name}: partition {dict(partition)} must give exactly "
            f"{list(spec.partition_by)} in that order"
        )
    # A show name has the shorter limit of every id built from it (layout.SHOW_NAME_MAX).
    return {k: layout.validate_show_name(v, k) if k == "show" else layout.validate_id(v, k)
            for k, v in partition.items()}


def _files(delta: Any, equals: Mapping[str, str]) -> list[tuple[str, int, int]]:
    """(path, size, rows) of the data files whose partition values match `equals`."""
    if delta is None:
        return []
    actions = pa.table(delta.get_add_actions(flatten=True))
    keep = None
    for key, value in equals.items():
        column = f"partition.{key}"
        if column not in actions.column_names:
            raise SchemaError(f"{key!r} is not a partition column of this table")
        match = pc.equal(actions.column(column), value)
        keep = match if keep is None else pc.and_(keep, match)
    if keep is not None:
        actions = actions.filter(keep)
    rows = actions.column("num_records").to_pylist() if "num_records" in \
        actions.column_names else [None] * actions.num_rows
    return sorted(zip(actions.column("path").to_pylist(),
                      actions.column("size_bytes").to_pylist(),
                      [r if r is not None else -1 for r in rows], strict=True))


def _digest_files(name: str, files: list[tuple[str, int, int]]) -> str:
    digest = hashlib.sha256(name.encode())
    digest.update(EMPTY_FINGERPRINT_OF.encode() if not files else b"")
    for path, size, _ in files:
        digest.update(f"{path}\0{size}\n".encode())
    return digest.hexdigest()


def _to_declared(data: pa.Table, schema: pa.Schema) -> pa.Table:
    """Read-back Arrow data -> `schema` (Delta stores fixed-size lists as lists)."""
    arrays = []
    for field in schema:
        column = data.column(field.name)
        arrays.append(column if column.type == field.type else column.cast(field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def _as_stored(data: pa.Table) -> pa.Table:
    """Delta has no fixed-size lists: store them as lists (`scan` casts them back)."""
    fields = [pa.field(f.name, pa.list_(f.type.value_type), f.nullable)
              if pa.types.is_fixed_size_list(f.type) else f for f in data.schema]
    return data.cast(pa.schema(fields))


def _holds_exactly(delta: Any, spec: TableSpec, partition: Mapping[str, str],
                   data: pa.Table) -> bool:
    """True when the partition's current rows equal `data` (the same rows, in any order)."""
    files = _files(delta, partition)
    if sum(rows for _, _, rows in files) != data.num_rows or any(r < 0 for *_, r in files):
        return False
    if not files:
        return data.num_rows == 0
    dataset = delta.to_pyarrow_dataset()
    expression = None
    for key, value in partition.items():
        term = pc.field(key) == value
        expression = term if expression is None else expression & term
    current = dataset.to_table(filter=expression, columns=data.column_names)
    key = [(c, "ascending") for c in spec.primary_key if c in data.column_names]
    try:
        current = _to_declared(current, data.schema)
        if key:  # a table's rows are a set: compare them in key order
            current, data = current.sort_by(key), data.sort_by(key)
        return current.equals(data)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return False


def write_partition(
    table: str | TableSpec, rows: Rows, settings: Settings, **partition: str
) -> WriteResult:
    """Validate `rows` and atomically replace the partition given by `partition`.

    One commit: the partition's old files are removed and the new one added in the same
    version. Rows identical to the partition's current rows commit nothing.
    """
    from deltalake import write_deltalake

    spec = _spec(table)
    values = _partition_values(spec, partition)
    data = conform(spec, rows, values)
    check_invariants(spec, data, values)
    full = _as_stored(data).combine_chunks()  # one batch: the file keeps the row order
    for key, value in values.items():
        full = full.append_column(pa.field(key, pa.string(), nullable=False),
                                  pa.array([value] * data.num_rows, pa.string()))
    where = tuple(values.items())
    for attempt in range(1, COMMIT_ATTEMPTS + 1):
        delta = _open(settings, spec)
        if delta is not None and _holds_exactly(delta, spec, values, data):
            return WriteResult(spec.name, where, data.num_rows, delta.version(),
                               _digest_files(spec.name, _files(delta, values)), committed=False)
        try:
            write_deltalake(
                delta if delta is not None else _table_uri(settings, spec), full,
                partition_by=list(spec.partition_by) or None, mode="overwrite",
                predicate=_predicate(values) if values else None,
                storage_options=None if delta is not None else storage_options(settings),
            )
        except Exception as exc:  # delta-rs raises several types for a lost race
            if attempt == COMMIT_ATTEMPTS or not _is_conflict(exc):
                if _is_conflict(exc):
                    raise StorageError(
                        f"table {spec.name}: could not commit {dict(values)} after "
                        f"{attempt} attempts, other writers kept winning: {exc}") from exc
                raise
            log.info("table %s %s: commit lost a race (%s); retrying", spec.name, values,
                     type(exc).__name__)
            time.sleep(random.uniform(0.01, 0.05) * attempt)
            continue
        after = _open(settings, spec)
        return WriteResult(spec.name, where, data.num_rows, after.version(),
                           _digest_files(spec.name, _files(after, values)))
    raise AssertionError("unreachable")


def _is_conflict(exc: Exception) -> bool:
    from deltalake.exceptions import CommitFailedError

    if isinstance(exc, CommitFailedError):
        return True
    text = str(exc).lower()
    return any(word in text for word in ("conflict", "concurrent", "already exists",
                                         "version already", "transaction failed"))


def delete_partition(table: str | TableSpec, settings: Settings, **partition: str) -> bool:
    """Remove one partition in one commit (a withdrawn video). True if it had rows."""
    return delete_where(table, settings, **partition) > 0


def delete_where(table: str | TableSpec, settings: Settings, **equals: str) -> int:
    """Remove every row whose partition columns equal `equals`, in one commit; rows removed.

    `equals` names a prefix-free subset of the partition columns (e.g. ``video_id=...`` of a
    table partitioned by method/show/video_id): all matching partitions go at once.
    """
    spec = _spec(table)
    unknown = [k for k in equals if k not in spec.partition_by]
    if unknown or not equals:
        raise SchemaError(f"table {spec.name}: delete by partition columns "
                          f"{list(spec.partition_by)}, got {sorted(equals)}")
    values = {k: layout.validate_id(v, k) for k, v in equals.items()}
    for attempt in range(1, COMMIT_ATTEMPTS + 1):
        delta = _open(settings, spec)
        if delta is None:
            return 0
        rows = sum(r for _, _, r in _files(delta, values))
        if not _files(delta, values):
            return 0
        try:
            delta.delete(_predicate(values))
            return rows
        except Exception as exc:
            if attempt == COMMIT_ATTEMPTS or not _is_conflict(exc):
                raise
            time.sleep(random.uniform(0.01, 0.05) * attempt)
    return 0


# --------------------------------------------------------------------------- reading


def exists(table: str | TableSpec, settings: Settings) -> bool:
    return _open(settings, _spec(table)) is not None


def table_version(table: str | TableSpec, settings: Settings) -> int | None:
    """The table's current version (None: never written)."""
    delta = _open(settings, _spec(table))
    return None if delta is None else delta.version()


def partitions(table: str | TableSpec, settings: Settings, **equals: str) -> list[dict[str, str]]:
    """Partition values of every partition holding data (optionally those matching `equals`)."""
    spec = _spec(table)
    delta = _open(settings, spec)
    if delta is None:
        return []
    actions = pa.table(delta.get_add_actions(flatten=True))
    if not spec.partition_by:
        return [{}] if actions.num_rows else []
    found = {tuple(actions.column(f"partition.{k}")[i].as_py() for k in spec.partition_by)
             for i in range(actions.num_rows)}
    out = [dict(zip(spec.partition_by, values, strict=True)) for values in sorted(found)]
    return [p for p in out if all(p.get(k) == v for k, v in equals.items())]


def scan(table: str | TableSpec, settings: Settings, version: int | None = None) -> pl.LazyFrame:
    """A committed snapshot of the table as a LazyFrame, declared columns and types.

    The snapshot is fixed when `scan` is called (or `version`, for time travel): later commits
    are not seen by this frame. A table never written is an empty frame with the schema.
    """
    spec = _spec(table)
    delta = _open(settings, spec, version)
    files = delta.file_uris() if delta is not None else []
    if not files:
        return pl.LazyFrame(schema=spec.polars_schema)
    # The files the snapshot names, read directly: data files are immutable, and our tables use
    # no deletion vectors or column mapping, so this is the version's content.
    frame = pl.scan_parquet(files, hive_partitioning=bool(spec.partition_by),
                            hive_schema=spec.hive_schema or None,
                            storage_options=storage_options(settings))
    present = frame.collect_schema()
    casts = []
    for name, dtype in spec.polars_schema.items():
        if name not in present:
            raise SchemaError(f"table {spec.name}: the stored table has no column {name!r}; "
                              "it was written with an older declaration (rebuild the table)")
        casts.append(pl.col(name) if present[name] == dtype else pl.col(name).cast(dtype))
    return frame.select(casts)


def read(table: str | TableSpec, settings: Settings, **equals: str) -> pl.DataFrame:
    """Collect a table, filtered on column equality (partition columns skip other files)."""
    frame = scan(table, settings)
    for key, value in equals.items():
        frame = frame.filter(pl.col(key) == value)
    return frame.collect()


def fingerprint(table: str | TableSpec, settings: Settings, version: int | None = None,
                **equals: str) -> str:
    """Fingerprint of the partitions matching `equals` (partition columns), from the log.

    Changes whenever their content changes (new files), never when another partition does;
    identical for a data root copied elsewhere. Reads no data. `version`: as of that table
    version (time travel; StorageError when the version is gone).
    """
    spec = _spec(table)
    unknown = [k for k in equals if k not in spec.partition_by]
    if unknown:
        raise SchemaError(f"table {spec.name}: fingerprint by partition columns "
                          f"{list(spec.partition_by)}, got {unknown}")
    values = {k: layout.validate_id(v, k) for k, v in equals.items()}
    return _digest_files(spec.name, _files(_open(settings, spec, version), values))


def fingerprints(table: str | TableSpec, settings: Settings,
                 partitions: list[Mapping[str, str]]) -> list[str]:
    """`fingerprint` of each of `partitions` (full partition values), reading the log once."""
    spec = _spec(table)
    delta = _open(settings, spec)
    if delta is None or not partitions:
        return [_digest_files(spec.name, []) for _ in partitions]
    actions = pa.table(delta.get_add_actions(flatten=True))
    keys = [f"partition.{k}" for k in spec.partition_by]
    columns = [actions.column(k).to_pylist() for k in keys] if spec.partition_by else []
    paths = actions.column("path").to_pylist()
    sizes = actions.column("size_bytes").to_pylist()
    rows = (actions.column("num_records").to_pylist() if "num_records" in actions.column_names
            else [None] * actions.num_rows)
    grouped: dict[tuple[str, ...], list[tuple[str, int, int]]] = {}
    for i, path in enumerate(paths):
        values = tuple(column[i] for column in columns)
        grouped.setdefault(values, []).append((path, sizes[i], rows[i] if rows[i] is not None
                                               else -1))
    out = []
    for partition in partitions:
        values = tuple(str(partition[k]) for k in spec.partition_by)
        out.append(_digest_files(spec.name, sorted(grouped.get(values, []))))
    return out


def empty_fingerprint(table: str | TableSpec) -> str:
    """The fingerprint of partitions that hold no file (never written, or deleted)."""
    return _digest_files(_spec(table).name, [])


def files_present(table: str | TableSpec, settings: Settings, version: int | None = None,
                  **equals: str) -> bool:
    """True when every data file of the matching partitions at `version` is still stored.

    `vacuum` deletes the files old versions need; their log entries stay, so a fingerprint
    alone cannot tell. Checked on local data roots (remote stores answer True).
    """
    spec = _spec(table)
    if settings.local_root is None:
        return True
    values = {k: layout.validate_id(v, k) for k, v in equals.items()}
    root = Path(_table_uri(settings, spec))
    return all((root / path).is_file() for path, _, _ in _files(_open(settings, spec, version),
                                                                values))


def rows_fingerprint(table: str | TableSpec, settings: Settings, columns: list[str],
                     **equals: str) -> str:
    """Content hash of some columns of the matching rows (any columns; reads the data).

    For a key that must not change when other columns of the same rows do (e.g. only a
    video's media hash out of its `videos` row).
    """
    frame = read(table, settings, **equals).select(columns).sort(columns)
    digest = hashlib.sha256(_spec(table).name.encode())
    for row in frame.iter_rows():
        digest.update(repr(row).encode())
    return digest.hexdigest()


def history(table: str | TableSpec, settings: Settings, limit: int | None = None) -> list[dict]:
    """The table's commits, newest first (version, timestamp, operation, parameters)."""
    delta = _open(settings, _spec(table))
    return [] if delta is None else list(delta.history(limit))


def vacuum(table: str | TableSpec, settings: Settings, retention_hours: int = 168,
           dry_run: bool = True) -> list[str]:
    """Delete data files no version younger than `retention_hours` needs (time travel ends)."""
    delta = _open(settings, _spec(table))
    if delta is None:
        return []
    return delta.vacuum(retention_hours=retention_hours, dry_run=dry_run,
                        enforce_retention_duration=False)
