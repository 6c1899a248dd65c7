"""How a table is declared: columns (the single source of truth), key, partitions, invariants.

The Arrow schema, the polars hive schema and the column names are all *derived* from the
declared columns (docs/architecture.md, rule 5); nothing else in the project retypes a column list.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import polars as pl
import pyarrow as pa

from storage_schemas.core.errors import SchemaError

SAMPLE_ROWS = 3  # offending rows quoted in an error message


# The unit of a column that is not a quantity (an id, a label, a flag, a path, text).
NO_UNIT = "-"


@dataclass(frozen=True)
class Column:
    """One declared column. `choices` and `bounds` become invariants automatically.

    `doc` says what the column means and `unit` what its numbers are measured in ("s", "m",
    "frames", "rad", a fraction "0-1", ...; `NO_UNIT` for ids, labels, flags and text). Both are
    required of every column (tests/storage_schemas/test_table_docs.py) and published in
    docs/tables.md and `gesturebot tables --columns`.
    """

    name: str
    type: pa.DataType
    nullable: bool = False
    doc: str = ""
    choices: tuple[str, ...] | None = None
    bounds: tuple[float | None, float | None] | None = None  # inclusive [lo, hi]
    unit: str | None = None

    @property
    def field(self) -> pa.Field:
        return pa.field(self.name, self.type, nullable=self.nullable)


def keypoints(n: int) -> pa.DataType:
    """A fixed-size float32 list (round-trips as polars Array(Float32, n))."""
    return pa.list_(pa.float32(), n)


@dataclass(frozen=True)
class Invariant:
    """A declared rule: `ok(df)` gives a boolean Series, True where the row satisfies it."""

    name: str
    description: str
    ok: Callable[[pl.DataFrame], pl.Series]
    columns: tuple[str, ...] = ()

    def violations(self, df: pl.DataFrame) -> pl.DataFrame:
        mask = self.ok(df).fill_null(False)
        return df.filter(~mask)


def not_null(column: str) -> Invariant:
    return Invariant(
        f"not_null({column})",
        f"{column} must not be null",
        lambda df: df.get_column(column).is_not_null(),
        (column,),
    )


def one_of(column: str, choices: Sequence[str]) -> Invariant:
    allowed = list(choices)
    return Invariant(
        f"one_of({column})",
        f"{column} must be one of {allowed}",
        lambda df: df.get_column(column).is_in(allowed) | df.get_column(column).is_null(),
        (column,),
    )


def in_range(column: str, lo: float | None, hi: float | None) -> Invariant:
    def ok(df: pl.DataFrame) -> pl.Series:
        values = df.get_column(column)
        if isinstance(values.dtype, pl.Array | pl.List):
            lo_ok = values.arr.min() >= lo if lo is not None else None
            hi_ok = values.arr.max() <= hi if hi is not None else None
            if isinstance(values.dtype, pl.List):
                lo_ok = values.list.min() >= lo if lo is not None else None
                hi_ok = values.list.max() <= hi if hi is not None else None
        else:
            lo_ok = values >= lo if lo is not None else None
            hi_ok = values <= hi if hi is not None else None
        mask = pl.Series([True] * len(values), dtype=pl.Boolean)
        for part in (lo_ok, hi_ok):
            if part is not None:
                mask = mask & part.fill_null(True)
        return mask

    return Invariant(f"in_range({column})", f"{column} must lie in [{lo}, {hi}]", ok, (column,))


def unique(columns: Sequence[str]) -> Invariant:
    cols = list(columns)
    return Invariant(
        f"unique({', '.join(cols)})",
        f"({', '.join(cols)}) must be unique",
        lambda df: ~df.select(cols).is_duplicated(),
        tuple(cols),
    )


def increasing(column: str, within: Sequence[str]) -> Invariant:
    """`column` strictly increases in row order within each group of `within`."""
    group = list(within)

    def ok(df: pl.DataFrame) -> pl.Series:
        prev = df.select(pl.col(column).shift(1).over(group)).to_series()
        return (df.get_column(column) > prev) | prev.is_null()

    return Invariant(
        f"increasing({column} within {', '.join(group)})",
        f"{column} must strictly increase within each ({', '.join(group)})",
        ok,
        (column, *group),
    )


def rule(name: str, description: str, expr: pl.Expr, columns: Sequence[str]) -> Invariant:
    """A row-wise rule from a polars expression (dbt-style `order_total - tax = subtotal`)."""
    return Invariant(name, description, lambda df: df.select(expr).to_series(), tuple(columns))


@dataclass(frozen=True)
class TableSpec:
    """A declared table. Partition columns are stored in the hive path, not in the file."""

    name: str
    doc: str
    columns: tuple[Column, ...]
    primary_key: tuple[str, ...]
    partition_by: tuple[str, ...] = ()
    extra_invariants: tuple[Invariant, ...] = field(default=())

    def __post_init__(self) -> None:
        names = self.column_names
        if len(set(names)) != len(names):
            raise ValueError(f"table {self.name}: duplicate column names")
        for col in (*self.primary_key, *self.partition_by):
            if col not in names:
                raise ValueError(f"table {self.name}: key/partition column {col!r} not declared")
        for col in self.partition_by:
            if self.column(col).type != pa.string() or self.column(col).nullable:
                raise ValueError(f"table {self.name}: partition column {col!r} must be string")

    @property
    def column_names(self) -> list[str]:
        return [c.name for c in self.columns]

    def column(self, name: str) -> Column:
        for c in self.columns:
            if c.name == name:
                return c
        raise KeyError(f"table {self.name} has no column {name!r}")

    def row(self, **values: Any) -> dict[str, Any]:
        """One row of this table, built from the declaration: every column, in declared order.

        Nullable columns left out are None; an unknown name or a missing non-nullable column is
        a SchemaError naming them, so a stage never retypes the column list.
        """
        unknown = sorted(set(values) - set(self.column_names))
        missing = [c.name for c in self.columns if not c.nullable and c.name not in values]
        if unknown or missing:
            raise SchemaError(f"table {self.name}: unknown columns {unknown}, missing columns "
                              f"{missing}; the declaration is storage_schemas/{self.name}.py")
        return {name: values.get(name) for name in self.column_names}

    @property
    def schema(self) -> pa.Schema:
        return pa.schema([c.field for c in self.columns])

    @property
    def file_schema(self) -> pa.Schema:
        """The schema stored inside each Parquet file (partition columns live in the path)."""
        return pa.schema([c.field for c in self.columns if c.name not in self.partition_by])

    @property
    def hive_schema(self) -> dict[str, pl.DataType]:
        return {c: pl.String() for c in self.partition_by}

    @property
    def polars_schema(self) -> pl.Schema:
        return pl.from_arrow(self.schema.empty_table()).schema

    @property
    def invariants(self) -> tuple[Invariant, ...]:
        derived: list[Invariant] = [unique(self.primary_key)]
        for c in self.columns:
            if not c.nullable:
                derived.append(not_null(c.name))
            if c.choices is not None:
                derived.append(one_of(c.name, c.choices))
            if c.bounds is not None:
                derived.append(in_range(c.name, *c.bounds))
        return (*derived, *self.extra_invariants)
