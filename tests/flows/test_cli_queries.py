"""The CLI as a user pipes it: column docs, CSV/Markdown when not a terminal, keypoints by name,
`--data-root` before or after the command, and the pipeline commands it offers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from flows.cli import app, hoist_data_root
from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import SKELETON
from storage_schemas.views import VIEW_SPECS
from tests.storage_schemas.factories import partition_of, valid_rows

runner = CliRunner()  # stdout is not a terminal here, as in `gesturebot ... | less`


@pytest.fixture
def filled(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Settings:
    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    for name, spec in TABLES.items():
        rows = valid_rows(spec, n=4)
        if name == "poses":  # distinct coordinates: keypoint k, axis a of row r = r + k / 100
            rows = [{**row, "keypoints_3d": [r + (3 * k + a) / 100 for k in range(12)
                                             for a in range(3)]}
                    for r, row in enumerate(rows)]
        io.write_partition(name, rows, settings, **partition_of(spec))
    return settings


def test_tables_columns_documents_every_column_as_markdown_when_piped() -> None:
    result = runner.invoke(app, ["tables", "--columns"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    for relation, columns in {**{n: s.columns for n, s in TABLES.items()},
                              **{n: v.columns for n, v in VIEW_SPECS.items()}}.items():
        assert f"## {relation} (" in out
        for column in columns:
            assert f"| {column.name} |" in out, (relation, column.name)
    assert "| time_s | double | s |" in out
    assert "| keypoints_3d | list<float>[36] | m |" in out
    one = runner.invoke(app, ["tables", "--columns", "clips"])
    assert "## clips (table)" in one.stdout and "## words" not in one.stdout
    bad = runner.invoke(app, ["tables", "--columns", "nope"])
    assert bad.exit_code == 1 and "unknown table or view 'nope'" in bad.output


def test_query_output_is_csv_when_piped_and_never_squeezed(filled: Settings) -> None:
    result = runner.invoke(app, ["query", "select source, video_id from videos order by source"])
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines() == ["source,video_id"] + [
        f"source-{i},video_id-{i}" for i in range(4)]
    md = runner.invoke(app, ["query", "select source from videos order by source limit 2",
                             "-f", "markdown"])
    assert md.stdout.splitlines() == ["| source |", "|---|", "| source-0 |", "| source-1 |"]


def test_keypoints_by_name_in_sql(filled: Settings) -> None:
    sql = ("select clip_id, right_wrist_x, right_wrist_z, head_top_visibility "
           "from pose_keypoints order by clip_id")
    result = runner.invoke(app, ["query", sql, "-f", "json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    i = SKELETON.index("right_wrist")
    assert [round(r["right_wrist_z"], 4) for r in rows] == [
        round(r + (3 * i + 2) / 100, 4) for r in range(4)]
    # The packed array by subscript: 1-based, keypoint k's axis a at 3 k + a + 1.
    indexed = runner.invoke(app, ["query", f"select keypoints_3d[{3 * i + 2 + 1}] as z from poses "
                                  "order by clip_id", "-f", "json"])
    assert indexed.exit_code == 0, indexed.output
    assert [round(r["z"], 4) for r in json.loads(indexed.stdout)] == [
        round(r["right_wrist_z"], 4) for r in rows]
    features = runner.invoke(app, ["query", "select count(*) as n from pose_features "
                                   "where method = 'vector' and belly_x is not null", "-f", "json"])
    assert json.loads(features.stdout) == [{"n": 4}]


def test_data_root_option_before_or_after_the_command(
        filled: Settings, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GESTUREBOT_DATA", str(tmp_path / "elsewhere"))  # an empty root
    sql = "select count(*) as n from clips"
    empty = runner.invoke(app, ["query", sql, "-f", "json"])
    assert json.loads(empty.stdout) == [{"n": 0}]
    before = runner.invoke(app, ["--data-root", filled.data_root, "query", sql, "-f", "json"])
    assert json.loads(before.stdout) == [{"n": 4}], before.output
    after = runner.invoke(app, hoist_data_root(["query", sql, "-f", "json",
                                                f"--data-root={filled.data_root}"]))
    assert json.loads(after.stdout) == [{"n": 4}], after.output


def test_hoist_data_root_moves_only_the_option() -> None:
    assert hoist_data_root(["query", "select 1", "--data-root", "/d", "-f", "csv"]) == [
        "--data-root", "/d", "query", "select 1", "-f", "csv"]
    assert hoist_data_root(["build", "m.toml"]) == ["build", "m.toml"]


def test_pipeline_commands_are_offered() -> None:
    result = runner.invoke(app, ["--help"], terminal_width=200)
    for command in ("build", "train", "evaluate", "retrain", "synthesize", "query", "tables"):
        assert command in result.stdout
    assert "--data-root" in result.stdout
    for command in ("evaluate", "retrain"):
        helped = runner.invoke(app, [command, "--help"], terminal_width=200)
        assert helped.exit_code == 0 and "--task-runner" in helped.stdout
