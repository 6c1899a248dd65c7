"""`gesturebot tables` and `gesturebot query` on an empty and a filled data root."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from flows.cli import app
from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tests.storage_schemas.factories import partition_of, valid_rows

runner = CliRunner()


@pytest.fixture
def env(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Settings:
    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    return settings


def _fill(settings: Settings) -> None:
    for name, spec in TABLES.items():
        io.write_partition(name, valid_rows(spec, n=4), settings, **partition_of(spec))


def test_tables_on_empty_root_lists_every_table(env: Settings) -> None:
    result = runner.invoke(app, ["tables"], terminal_width=400)
    assert result.exit_code == 0, result.output
    for name in TABLES:
        assert name in result.output
    assert "keypoints_3d" in result.output  # the schema is shown


def test_query_count_on_empty_and_filled_root(env: Settings) -> None:
    empty = runner.invoke(app, ["query", "select count(*) as n from poses", "-f", "json"])
    assert empty.exit_code == 0, empty.output
    assert json.loads(empty.stdout) == [{"n": 0}]
    _fill(env)
    filled = runner.invoke(app, ["query", "select count(*) as n from poses", "-f", "json"])
    assert json.loads(filled.stdout) == [{"n": 4}]
    pretty = runner.invoke(app, ["query", "select count(*) as n from poses"])
    assert pretty.exit_code == 0 and "4" in pretty.stdout
    listing = runner.invoke(app, ["tables"], terminal_width=400)
    assert listing.exit_code == 0


def test_query_joins_tables_and_writes_files(env: Settings, tmp_path) -> None:
    _fill(env)
    sql = ("select c.clip_id, count(*) as n from clips c join words w "
           "on c.video_id = w.video_id group by c.clip_id order by c.clip_id")
    csv = runner.invoke(app, ["query", sql, "--format", "csv"])
    assert csv.exit_code == 0, csv.output
    assert csv.stdout.splitlines()[0] == "clip_id,n"
    assert len(csv.stdout.splitlines()) == 5
    out = tmp_path / "poses.parquet"
    written = runner.invoke(app, ["query", "select * from poses", "-f", "parquet", "-o", str(out)])
    assert written.exit_code == 0, written.output
    import polars as pl

    assert pl.read_parquet(out).height == 4


def test_csv_turns_list_columns_into_json_cells(env: Settings) -> None:
    _fill(env)
    result = runner.invoke(app, ["query", "select sample_id, words, step_mask from samples",
                                 "-f", "csv"])
    assert result.exit_code == 0, result.output
    header, first = result.stdout.splitlines()[:2]
    assert header == "sample_id,words,step_mask"
    assert '[""words-0""]' in first and "[true, true" in first


@pytest.mark.parametrize(("sql", "message"), [
    ("select * from nope", "nope"),
    ("selec count(*) from poses", "query failed"),
])
def test_bad_queries_are_one_clear_line(env: Settings, sql: str, message: str) -> None:
    result = runner.invoke(app, ["query", sql])
    assert result.exit_code == 1
    assert message in result.output
    assert "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) <= 2
