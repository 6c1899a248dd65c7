"""`gesturebot query` only reads the project's tables (README "Reliability", query attacks).

Every attack here was a working exploit before the sandbox: it wrote a file, replaced a table
partition behind the writer's back, read a file outside the data root, made an HTTP request,
or aborted the process on a memory-heavy query.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

from flows.cli import app
from storage_schemas import TABLES, io
from storage_schemas import query as sandbox
from storage_schemas.core.settings import Settings
from tests.helpers import REPO_ROOT
from tests.loopback import serve_site
from tests.storage_schemas.factories import partition_of, valid_rows

runner = CliRunner()


@pytest.fixture
def env(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Settings:
    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    for name, spec in TABLES.items():
        io.write_partition(name, valid_rows(spec, n=4), settings, **partition_of(spec))
    return settings


def _refused(result, *words: str) -> None:  # noqa: ANN001 - a click Result
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    assert "query refused" in result.output or "query failed" in result.output, result.output
    for word in words:
        assert word.lower() in result.output.lower(), result.output


def test_copy_to_a_file_is_refused_and_writes_nothing(env: Settings, tmp_path: Path) -> None:
    target = tmp_path / "some-file"
    target.write_text("precious\n")
    result = runner.invoke(app, ["query", f"copy (select 'pwned' as x) to '{target}' "
                                          "(format csv)"])
    _refused(result, "COPY")
    assert target.read_text() == "precious\n"


def test_copy_over_a_table_partition_is_refused(env: Settings) -> None:
    before = io.read("clips", env)
    data_file = next(Path(env.data_root, "tables", "clips").rglob("*.parquet"))
    content = data_file.read_bytes()
    result = runner.invoke(app, ["query", f"copy videos to '{data_file}' (format parquet)"])
    _refused(result, "COPY")
    assert data_file.read_bytes() == content
    assert io.read("clips", env).equals(before)


@pytest.mark.parametrize("sql", [
    "select * from read_csv('/etc/passwd')",
    "select * from read_csv_auto('/etc/passwd')",
    "select * from read_text('/etc/passwd')",
    "select * from read_blob('/etc/passwd')",
    "select * from read_parquet('/tmp/*.parquet')",
    "select * from read_json('/etc/passwd')",
    "select * from glob('/etc/*')",
    "select * from '/etc/passwd'",
    "select * from \"/etc/passwd\"",
    "select * from query('select 1')",
    "select * from duckdb_settings()",
    "select * from parquet_metadata('/tmp/x.parquet')",
    "with t as (select * from read_csv('/etc/passwd')) select * from t",
    "select (select count(*) from read_csv('/etc/passwd')) as n",
    "select * from poses union all select * from read_csv('/etc/passwd')",
    "select * from information_schema.tables",
    "select * from main.poses",
])
def test_files_and_catalog_are_not_readable(env: Settings, sql: str) -> None:
    result = runner.invoke(app, ["query", sql])
    _refused(result)
    assert "root:" not in result.output


@pytest.mark.parametrize(("sql", "word"), [
    ("insert into clips select * from clips", "INSERT"),
    ("delete from clips", "DELETE"),
    ("update clips set kept = false", "UPDATE"),
    ("create table x as select 1", "CREATE"),
    ("drop table clips", "DROP"),
    ("attach '/tmp/other.db' as other", "ATTACH"),
    ("pragma enable_external_access", "PRAGMA"),
    ("set enable_external_access = true", "SET"),
    ("install httpfs", "INSTALL"),
    ("load httpfs", "LOAD"),
    ("export database '/tmp/out'", "EXPORT"),
    ("select 1; copy (select 1) to '/tmp/x.csv'", "2 statements"),
])
def test_statements_that_are_not_queries_are_refused(env: Settings, sql: str, word: str) -> None:
    result = runner.invoke(app, ["query", sql])
    _refused(result, word)


def test_http_is_never_requested(env: Settings) -> None:
    with serve_site() as site:
        site.files["/x.csv"] = (b"a,b\n1,2\n", "text/csv")
        for sql in (f"select * from read_csv('{site.url}/x.csv')",
                    f"select * from '{site.url}/x.csv'"):
            _refused(runner.invoke(app, ["query", sql]))
        assert sum(site.requests.values()) == 0


def test_the_sandbox_holds_even_without_the_parser(env: Settings) -> None:
    """DuckDB's own sandbox, the second guard: a statement that slipped past the check fails."""
    import duckdb

    from storage_schemas.query import run_read_only

    original = sandbox.check_read_only
    try:
        sandbox.check_read_only = lambda sql: (sql, frozenset({"clips"}))  # type: ignore
        for sql in ("select * from read_csv('/etc/passwd')",
                    f"copy clips to '{env.data_root}/x.csv'",
                    "set enable_external_access = true"):
            with pytest.raises(sandbox.QueryError), run_read_only(sql, env) as result:
                list(result)
        assert not Path(env.data_root, "x.csv").exists()
    finally:
        sandbox.check_read_only = original
    assert duckdb  # imported: the sandbox is DuckDB's


def test_ordinary_queries_still_work(env: Settings) -> None:
    sql = ("with c as (select clip_id, video_id from clips) "
           "select c.clip_id, count(*) as n from c join words w on c.video_id = w.video_id "
           "group by c.clip_id order by c.clip_id")
    result = runner.invoke(app, ["query", sql, "-f", "json"])
    assert result.exit_code == 0, result.output
    assert len(json.loads(result.stdout)) == 4
    status = runner.invoke(app, ["query", "select count(*) as n from clip_status", "-f", "json"])
    assert json.loads(status.stdout) == [{"n": 4}]
    series = runner.invoke(app, ["query", "select count(*) as n from range(10)", "-f", "csv"])
    assert series.stdout.splitlines() == ["n", "10"]
    upper = runner.invoke(app, ["query", "SELECT COUNT(*) AS n FROM Poses", "-f", "json"])
    assert json.loads(upper.stdout) == [{"n": 4}], upper.output


def test_empty_results_keep_their_columns(env: Settings, tmp_path: Path) -> None:
    csv = runner.invoke(app, ["query", "select clip_id, speaker from clips where false",
                              "-f", "csv"])
    assert csv.exit_code == 0 and csv.stdout.splitlines() == ["clip_id,speaker"], csv.output
    js = runner.invoke(app, ["query", "select clip_id from clips where false", "-f", "json"])
    assert json.loads(js.stdout) == []
    out = tmp_path / "empty.parquet"
    pq = runner.invoke(app, ["query", "select clip_id from clips where false", "-f", "parquet",
                             "-o", str(out)])
    assert pq.exit_code == 0, pq.output
    assert pl.read_parquet(out).columns == ["clip_id"]


def test_table_format_says_when_rows_are_left_out(env: Settings) -> None:
    result = runner.invoke(app, ["query", "select * from range(100)", "--limit", "5",
                                 "-f", "table"])
    assert result.exit_code == 0, result.output
    assert "first 5 rows shown" in result.output


def test_memory_heavy_query_is_a_clear_error_not_an_abort(env: Settings) -> None:
    """A real CLI process: before, a big query under a memory limit ended in SIGABRT."""
    sql = "select string_agg(repeat('x', 1000), ',') from range(2000000)"
    done = subprocess.run(
        [sys.executable, "-m", "flows.cli", "query", sql, "--memory-limit", "64MB"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "GESTUREBOT_DATA": env.data_root})
    assert done.returncode == 1, (done.returncode, done.stderr[-2000:])
    assert "more memory than its limit (64MB)" in done.stderr
    assert "--memory-limit" in done.stderr
    assert "Traceback" not in done.stderr
    spill = sandbox.temp_directory(env)
    assert spill.is_relative_to(Path(env.data_root))


def test_bad_memory_limit_is_named(env: Settings) -> None:
    result = runner.invoke(app, ["query", "select 1", "--memory-limit", "lots"])
    assert result.exit_code == 1
    assert "memory limit='lots'" in result.output and "4GB" in result.output


@pytest.mark.parametrize("sql", [
    "select 1 as x", "select * from poses p join clips c using (clip_id) limit 3",
    "select video_id from clips union select video_id from words",
    "select unnest([1, 2, 3]) as x", "select * from generate_series(1, 3)",
])
def test_check_accepts_plain_reads(sql: str) -> None:
    checked, _ = sandbox.check_read_only(sql)
    assert checked.lower().startswith(("select", "with", "(select"))
