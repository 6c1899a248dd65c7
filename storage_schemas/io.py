"""The one Parquet writer and reader.

`write_partition` casts rows to the declared schema (a mismatch names the table, the column and
sample rows), checks every declared invariant, and replaces the partition atomically: the file is
written under a temporary name in the partition folder and renamed over `data.parquet`, so an
exception or a kill mid-write leaves the previous partition intact and no temporary file behind.
A partition is one file: writing it again replaces it, never duplicates rows.

`scan` returns a polars LazyFrame with an explicit hive schema, so filters on partition columns
prune folders (polars infers `video_id=0012` as an integer otherwise; docs/design.md).
"""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from pyarrow import fs as pafs

from storage_schemas import get_table, layout
from storage_schemas.core.errors import InvariantError, SchemaError
from storage_schemas.core.settings import Settings
from storage_schemas.table import SAMPLE_ROWS, TableSpec

Rows = pa.Table | pl.DataFrame | list[dict[str, Any]]


@dataclass(frozen=True)
class WriteResult:
    """What a write produced: where, how many rows, and the content hash of the file."""

    table: str
    path: str
    rows: int
    sha256: str


def _as_arrow(table: TableSpec, rows: Rows) -> pa.Table:
    if isinstance(rows, pa.Table):
        return rows
    if isinstance(rows, pl.DataFrame):
        return rows.to_arrow()
    if isinstance(rows, list):
        if not rows:
            return table.file_schema.empty_table()
        names = list(dict.fromkeys(k for row in rows for k in row))
        return pa.table({n: pa.array([row.get(n) for row in rows], from_pandas=False)
                         if not _declared_nested(table, n)
                         else pa.array([row.get(n) for row in rows], type=table.column(n).type)
                         for n in names})
    raise SchemaError(f"table {table.name}: cannot write rows of type {type(rows).__name__}")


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


def write_partition(
    table: str | TableSpec, rows: Rows, settings: Settings, **partition: str
) -> WriteResult:
    """Validate `rows` and atomically replace the partition given by `partition`."""
    spec = get_table(table) if isinstance(table, str) else table
    if tuple(partition) != spec.partition_by:
        raise SchemaError(
            f"table {spec.name}: partition {dict(partition)} must give exactly "
            f"{list(spec.partition_by)} in that order"
        )
    partition = {k: layout.validate_id(v, k) for k, v in partition.items()}
    data = conform(spec, rows, partition)
    check_invariants(spec, data, partition)

    buffer = pa.BufferOutputStream()
    pq.write_table(data, buffer, compression="zstd")
    payload = buffer.getvalue()
    digest = hashlib.sha256(payload).hexdigest()

    fs, root = layout.filesystem(settings)
    folder = layout.partition_path(root, spec.name, partition)
    final = f"{folder}/{layout.PARTITION_FILE}"
    temp = f"{folder}/{layout.TEMP_PREFIX}{uuid.uuid4().hex}.parquet"
    fs.create_dir(folder, recursive=True)
    _remove_stale_temporaries(fs, folder)
    try:
        with fs.open_output_stream(temp) as out:
            out.write(payload)
        fs.move(temp, final)
    finally:
        if fs.get_file_info(temp).type != pafs.FileType.NotFound:
            fs.delete_file(temp)
    return WriteResult(spec.name, final, data.num_rows, digest)


def _remove_stale_temporaries(fs: pafs.FileSystem, folder: str) -> None:
    """Delete temporary files a killed writer left in this partition (readers never see them).

    One task owns a partition at a time (its key is the partition), so any temporary file
    present before this write belongs to a write that died.
    """
    for info in fs.get_file_info(pafs.FileSelector(folder)):
        if info.type == pafs.FileType.File and info.base_name.startswith(layout.TEMP_PREFIX):
            fs.delete_file(info.path)


def delete_partition(table: str | TableSpec, settings: Settings, **partition: str) -> bool:
    """Remove one partition (e.g. a video withdrawn from a show). True if it existed."""
    spec = get_table(table) if isinstance(table, str) else table
    fs, root = layout.filesystem(settings)
    partition = {k: layout.validate_id(v, k) for k, v in partition.items()}
    folder = layout.partition_path(root, spec.name, partition)
    if fs.get_file_info(folder).type == pafs.FileType.NotFound:
        return False
    fs.delete_dir(folder)
    return True


def partition_files(table: str | TableSpec, settings: Settings) -> list[str]:
    """Every committed partition file of a table (temporary files excluded)."""
    spec = get_table(table) if isinstance(table, str) else table
    fs, root = layout.filesystem(settings)
    base = layout.table_path(root, spec.name)
    if fs.get_file_info(base).type == pafs.FileType.NotFound:
        return []
    infos = fs.get_file_info(pafs.FileSelector(base, recursive=True))
    return sorted(
        i.path for i in infos
        if i.type == pafs.FileType.File and i.base_name == layout.PARTITION_FILE
    )


def _storage_options(settings: Settings) -> dict[str, str] | None:
    if settings.local_root is not None:
        return None
    options = {"aws_allow_http": "true"} if (settings.s3_endpoint_url or "").startswith(
        "http://") else {}
    if settings.s3_endpoint_url:
        options["aws_endpoint_url"] = settings.s3_endpoint_url
    return options or None


def scan(table: str | TableSpec, settings: Settings) -> pl.LazyFrame:
    """All partitions of a table as a LazyFrame, columns in declared order (empty if none)."""
    spec = get_table(table) if isinstance(table, str) else table
    files = partition_files(spec, settings)
    if not files:
        return pl.LazyFrame(schema=spec.polars_schema)
    base = layout.table_uri(settings, spec.name)
    if spec.partition_by:
        source = f"{base}/" + "/".join("*" for _ in spec.partition_by) + \
            f"/{layout.PARTITION_FILE}"
    else:
        source = f"{base}/{layout.PARTITION_FILE}"
    frame = pl.scan_parquet(
        source,
        hive_partitioning=bool(spec.partition_by),
        hive_schema=spec.hive_schema or None,
        storage_options=_storage_options(settings),
    )
    return frame.select(spec.column_names)


def read(table: str | TableSpec, settings: Settings, **equals: str) -> pl.DataFrame:
    """Collect a table, filtered on column equality (partition columns prune folders)."""
    frame = scan(table, settings)
    for key, value in equals.items():
        frame = frame.filter(pl.col(key) == value)
    return frame.collect()


def fingerprint(table: str | TableSpec, settings: Settings, **equals: str) -> str:
    """A content fingerprint of a table's partitions (for cache keys): hash of file hashes."""
    spec = get_table(table) if isinstance(table, str) else table
    fs, root = layout.filesystem(settings)
    segments = [f"/{k}={layout.validate_id(v, k)}/" for k, v in equals.items()]
    digest = hashlib.sha256(spec.name.encode())
    for path in partition_files(spec, settings):
        if not all(segment in path for segment in segments):
            continue
        with fs.open_input_stream(path) as stream:
            digest.update(path.removeprefix(root).encode())
            digest.update(hashlib.sha256(stream.readall()).digest())
    return digest.hexdigest()
