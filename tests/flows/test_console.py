"""Bracketed text survives every CLI print (README "Reliability", markup attacks).

Before: rich read `[show]` as markup and dropped it (`missing table ` for `missing table
[show]`), failed-branch names like `estimate_poses[ep-1]` lost their video, and a query naming
`"[/]"` crashed with a 47-line MarkupError.
"""

from __future__ import annotations

import pytest
import typer
from prefect.states import Completed, Failed
from typer.testing import CliRunner

from flows import console
from flows.cli import app
from flows.commands import _report
from storage_schemas.core.settings import Settings

runner = CliRunner()
NASTY = ["[show]", "[/]", "[bold red]x[/]", "estimate_poses[ep-1]", "[link=http://x]y[/link]",
         "a [/] b [", "\\[escaped]"]


@pytest.mark.parametrize("value", NASTY)
def test_every_helper_prints_values_verbatim(value: str, capsys: pytest.CaptureFixture) -> None:
    console.say(f"name {value}")
    console.note("remark ", (value, "bold"))
    console.error(f"missing table {value}")
    view = console.table(f"title {value}", [(value, {})])
    console.add_row(view, value)
    console.show(view)
    captured = capsys.readouterr()
    assert f"name {value}" in captured.out
    assert f"remark {value}" in captured.err
    assert f"error: missing table {value}" in captured.err
    assert captured.out.count(value) == 4  # line, title, header, cell


def test_query_naming_a_bracketed_table_is_one_clear_line(settings: Settings,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    result = runner.invoke(app, ["query", 'select * from "[/]"'])
    assert result.exit_code == 1
    assert "MarkupError" not in result.output and "Traceback" not in result.output
    assert "'[/]' is not a table or view" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_query_values_with_brackets_are_shown(settings: Settings,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    result = runner.invoke(app, ["query", "select '[bold]x[/]' as \"[show]\""],
                           terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "[bold]x[/]" in result.output and "[show]" in result.output


def test_failed_branch_names_keep_their_video(capsys: pytest.CaptureFixture) -> None:
    """A real Prefect state, as `gesturebot build` reports it."""
    state = Failed(message="build-dataset [show]: 1 branch(es) failed (estimate_poses[ep-1])")
    with pytest.raises(typer.Exit):
        _report(state)
    err = capsys.readouterr().err
    assert "estimate_poses[ep-1]" in err and "build-dataset [show]" in err
    _report(Completed(name="[done]"))
    assert "[done]" in capsys.readouterr().out
