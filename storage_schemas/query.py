"""Read-only SQL over the project's tables and views: what `gesturebot query` runs.

A query may only read: one SELECT (WITH, UNION, ... included) over the declared tables and
views, by name. Two independent guards make sure of it:

1. **The statement is parsed** (sqlglot, DuckDB dialect) and refused unless it is a single
   query whose every table reference is a table or view of ours (or a CTE of the query), with no
   table function that reads files, URLs or the catalog (`read_csv`, `read_parquet`, `glob`,
   `read_text`, `query`, `duckdb_settings()`, a string used as a table, ...). COPY, INSERT,
   CREATE, ATTACH, PRAGMA, SET, INSTALL and LOAD are not queries and are refused by name.
   The SQL that runs is regenerated from the checked tree, so what was checked is what runs.
2. **DuckDB runs it sandboxed**: the tables are registered as Arrow scans of their committed
   snapshots (polars reads the files, not DuckDB), then `enable_external_access=false` (no
   file, network or extension access of any kind) and `lock_configuration=true` (no `SET`
   can undo it). A `memory_limit` and a `temp_directory` inside the data root make a
   memory-heavy query spill, and then fail with `QueryError`, instead of exhausting the
   machine or aborting the process.

Each table is read at its current committed version when the query starts: a build
committing meanwhile is not seen half-way.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa

from storage_schemas import TABLES, io, views
from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.settings import Settings

DEFAULT_MEMORY_LIMIT = "2GB"
# Spill files of one query; beyond this the query fails (a runaway sort must not fill the disk
# the tables live on).
DEFAULT_TEMP_LIMIT = "10GB"
QUERY_TEMP_DIR = ("tmp", "query")
BATCH_ROWS = 65_536

# Table functions that only generate values: everything else in FROM is refused.
ALLOWED_TABLE_FUNCTIONS = frozenset({"range", "generate_series", "unnest"})
# Scalar functions that reach outside the query (files, environment, URLs, extensions).
_FORBIDDEN_FUNCTION = re.compile(
    r"^(read_.*|.*_scan|glob|sniff_csv|parquet_.*|iceberg_.*|query|query_table|getenv|"
    r"http_.*|load_.*|install_.*|duckdb_.*|pragma_.*|checkpoint|force_checkpoint|"
    r"current_setting|enable_.*|disable_.*|.*_file|.*_files)$",
    re.IGNORECASE)
_MEMORY = re.compile(r"\d+(\.\d+)?\s*(B|KB|MB|GB|TB|KiB|MiB|GiB|TiB)", re.IGNORECASE)


class QueryError(GesturebotError):
    """A query was refused (it does not only read our tables) or failed while running."""


def names() -> tuple[str, ...]:
    """Every name a query can read: the tables, then the views."""
    return (*TABLES, *views.VIEWS)


def _what_is_allowed() -> str:
    return (f"gesturebot query runs one read-only SELECT (or WITH ... SELECT) over the tables "
            f"{', '.join(TABLES)} and the views {', '.join(views.VIEWS)}")


def _refuse(reason: str) -> QueryError:
    return QueryError(f"query refused: {reason}. {_what_is_allowed()}")


def _function_name(node) -> str:  # noqa: ANN001 - a sqlglot expression
    from sqlglot import exp

    if isinstance(node, exp.Anonymous):
        return str(node.name)
    return node.sql_name()


# Statements that are not queries, named when the parser does not know them either.
_STATEMENT_WORDS = {
    "ALTER", "ANALYZE", "ATTACH", "BEGIN", "CALL", "CHECKPOINT", "COMMIT", "COPY", "CREATE",
    "DELETE", "DETACH", "DROP", "EXPORT", "FORCE", "IMPORT", "INSERT", "INSTALL", "LOAD",
    "MERGE", "PRAGMA", "PREPARE", "EXECUTE", "RESET", "ROLLBACK", "SET", "TRUNCATE", "UPDATE",
    "USE", "VACUUM"}


def _first_word(sql: str) -> str | None:
    words = re.findall(r"\(|[A-Za-z_]+", re.sub(r"--[^\n]*|/\*.*?\*/", " ", sql, flags=re.S))
    return words[0].upper() if words else None


def check_read_only(sql: str) -> tuple[str, frozenset[str]]:
    """The SQL to run (regenerated from the checked tree) and the tables/views it reads.

    Raises QueryError naming what is not allowed: a statement other than a query, several
    statements, a name that is not a table or view of ours, a table function, a function
    that reaches outside the query.
    """
    import sqlglot
    from sqlglot import exp
    from sqlglot.errors import ParseError, TokenError

    try:
        statements = [s for s in sqlglot.parse(sql, read="duckdb") if s is not None]
    except (ParseError, TokenError) as exc:
        keyword = _first_word(sql)
        if keyword in _STATEMENT_WORDS:
            raise _refuse(f"{keyword} is not a read-only query") from None
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise QueryError(f"query failed: cannot parse the SQL ({first}). "
                         f"{_what_is_allowed()}") from None
    if not statements:
        raise QueryError(f"query failed: no SQL statement given. {_what_is_allowed()}")
    if len(statements) > 1:
        raise _refuse(f"{len(statements)} statements given; give exactly one")
    (tree,) = statements
    if not isinstance(tree, exp.Query):
        kind = tree.key.upper() if not isinstance(tree, exp.Command) else \
            str(tree.this).upper()
        raise _refuse(f"{kind} is not a read-only query")
    if any(isinstance(node, exp.Into) for node in tree.walk()):
        raise _refuse("SELECT ... INTO writes a table")

    ctes = {cte.alias_or_name.lower() for cte in tree.find_all(exp.CTE)}
    known = {n.lower(): n for n in names()}
    read: set[str] = set()
    for node in tree.walk():
        if isinstance(node, exp.Table):
            target = node.this
            if isinstance(target, exp.Func):
                function = _function_name(target).lower()
                if function not in ALLOWED_TABLE_FUNCTIONS:
                    raise _refuse(f"table function {function}() is not allowed (it can read "
                                  "files, URLs or the database catalog)")
                continue
            if isinstance(target, exp.Literal) or (
                    isinstance(target, exp.Identifier) and not isinstance(target.this, str)):
                raise _refuse(f"{target.sql(dialect='duckdb')} is not a table of ours "
                              "(files are not read by name)")
            if node.args.get("db") is not None or node.args.get("catalog") is not None:
                raise _refuse(f"{node.sql(dialect='duckdb')}: a qualified name; write the "
                              "table's plain name")
            name = node.name.lower()
            if name in ctes:
                continue
            if name not in known:
                raise _refuse(f"{node.name!r} is not a table or view (files and other "
                              "databases cannot be read)")
            read.add(known[name])
        elif isinstance(node, exp.Func):
            function = _function_name(node)
            if _FORBIDDEN_FUNCTION.match(function):
                raise _refuse(f"function {function}() is not allowed (it reaches outside the "
                              "tables)")
    return tree.sql(dialect="duckdb"), frozenset(read)


def _check_size(value: str, what: str) -> str:
    if not _MEMORY.fullmatch(value.strip()):
        raise QueryError(f"{what}={value!r}: write a size such as 512MB or 4GB")
    return value.strip()


def temp_directory(settings: Settings) -> Path:
    """Where a query spills: inside the data root (its local working folder for remote roots)."""
    return settings.local_path(*QUERY_TEMP_DIR)


def _frame(name: str, settings: Settings):  # noqa: ANN202 - a polars LazyFrame
    import polars as pl

    frame = io.scan(TABLES[name], settings) if name in TABLES else views.VIEWS[name](settings)
    # Fixed-size arrays as lists: `keypoints_3d[3 * k + a + 1]` subscripts (1-based) work on
    # both, and lists are what every Arrow consumer of a result reads.
    arrays = {c: t.inner for c, t in frame.collect_schema().items() if isinstance(t, pl.Array)}
    return frame.with_columns(pl.col(c).cast(pl.List(inner)) for c, inner in arrays.items())


@contextmanager
def run_read_only(sql: str, settings: Settings, memory_limit: str = DEFAULT_MEMORY_LIMIT,
                  temp_limit: str = DEFAULT_TEMP_LIMIT) -> Iterator[Result]:
    """Check `sql` with `check_read_only` and run it sandboxed; yields the result's batches.

    The batches stream (a large result is never held whole); an out-of-memory or other
    DuckDB error while they are read is raised as QueryError too. The result's `schema` is
    known before any row (an empty result still has its columns).
    """
    import duckdb

    checked, read = check_read_only(sql)
    memory_limit = _check_size(memory_limit, "memory limit")
    temp_limit = _check_size(temp_limit, "temp limit")
    spill = temp_directory(settings)
    spill.mkdir(parents=True, exist_ok=True)
    # Settings given at connect time: temp_directory cannot change once external access is off.
    con = duckdb.connect(config={
        "memory_limit": memory_limit,
        "temp_directory": str(spill),
        "max_temp_directory_size": temp_limit,
        "autoinstall_known_extensions": False,
        "autoload_known_extensions": False,
        # No lookups of Python variables by table name (DuckDB's replacement scans).
        "python_enable_replacements": False,
    })
    try:
        for name in sorted(read):
            con.register(name, _frame(name, settings))
        con.execute("SET enable_external_access = false")
        con.execute("SET lock_configuration = true")
        try:
            reader = con.sql(checked).to_arrow_reader(BATCH_ROWS)
        except duckdb.Error as exc:
            raise _failure(exc, memory_limit) from None
        yield Result(reader, memory_limit)
    finally:
        con.close()


class Result:
    """A running query's result: its `schema`, and its record batches as they are computed."""

    def __init__(self, reader: pa.RecordBatchReader, memory_limit: str) -> None:
        self.schema: pa.Schema = reader.schema
        self._reader = reader
        self._memory_limit = memory_limit

    def __iter__(self) -> Iterator[pa.RecordBatch]:
        import duckdb

        try:
            yield from self._reader
        except (duckdb.Error, pa.ArrowException) as exc:
            raise _failure(exc, self._memory_limit) from None


def _failure(exc: Exception, memory_limit: str) -> QueryError:
    import duckdb

    text = str(exc).strip()
    first = text.splitlines()[0] if text else type(exc).__name__
    if isinstance(exc, duckdb.OutOfMemoryException) or "Out of Memory" in text:
        return QueryError(
            f"query needs more memory than its limit ({memory_limit}): {first}. Narrow it "
            "(filter on show / video_id, select fewer columns, aggregate) or raise "
            "--memory-limit")
    return QueryError(f"query failed: {first} (tables: {', '.join(TABLES)}; views: "
                      f"{', '.join(views.VIEWS)})")
