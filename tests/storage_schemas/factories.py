"""Factory rows for every declared table, derived from the schema itself.

Values come from each column's type, choices and bounds, so a column added to a schema gets a
valid value without touching this file; `OVERRIDES` holds what cross-column rules need.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

import pyarrow as pa

from storage_schemas import TABLES
from storage_schemas.table import Column, TableSpec

PARTITION_VALUES = {"show": "synth", "video_id": "vid-001", "method": "vector", "kind": "listening"}

# Cross-column rules the generic values would break.
OVERRIDES: dict[str, dict[str, Any]] = {
    "clips": {"end_s": lambda i: i + 2.0, "start_s": lambda i: float(i)},
    "words": {"end_s": lambda i: i + 0.4, "start_s": lambda i: float(i)},
    "normalization_stats": {"k_min": lambda i: [-1.0, -1.0, -1.0], "k_max": lambda i: [1.0] * 3},
    "videos": {"status": lambda i: "ok", "error": lambda i: None},
    "samples": {"start_s": lambda i: float(i), "end_s": lambda i: i + 2.8,
                "n_steps": lambda i: 7, "n_words": lambda i: 7,
                "speaker_role": lambda i: "guest", "target_role": lambda i: "host"},
}


def _value(column: Column, i: int) -> Any:
    t = column.type
    if column.choices:
        return column.choices[0]
    lo = column.bounds[0] if column.bounds and column.bounds[0] is not None else None
    if pa.types.is_fixed_size_list(t):
        inner = t.value_type
        if pa.types.is_boolean(inner):
            return [True] * t.list_size
        return [float(lo or 0.0)] * t.list_size
    if pa.types.is_list(t):
        return [f"{column.name}-{i}"] if pa.types.is_string(t.value_type) else []
    if pa.types.is_string(t):
        return f"{column.name}-{i}"
    if pa.types.is_boolean(t):
        return True
    if pa.types.is_integer(t):
        return int(lo if lo is not None else i)
    if pa.types.is_floating(t):
        return float(lo if lo is not None else i) + (0.0 if lo is not None else 0.5)
    if pa.types.is_timestamp(t):
        return dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    raise NotImplementedError(f"no factory value for {t}")


def partition_of(table: TableSpec) -> dict[str, str]:
    return {k: PARTITION_VALUES[k] for k in table.partition_by}


def valid_rows(table: TableSpec | str, n: int = 3) -> list[dict[str, Any]]:
    spec = TABLES[table] if isinstance(table, str) else table
    part = partition_of(spec)
    overrides = OVERRIDES.get(spec.name, {})
    if set(spec.primary_key) <= set(part):
        n = 1  # one row per partition (e.g. video_poses): more would repeat the key
    rows = []
    for i in range(n):
        row = {}
        for column in spec.columns:
            if column.name in part:
                row[column.name] = part[column.name]
            elif column.name in overrides:
                row[column.name] = overrides[column.name](i)
            else:
                row[column.name] = _value(column, i)
        rows.append(row)
    return rows
