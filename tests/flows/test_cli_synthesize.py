"""`gesturebot synthesize` refuses a bad --out or --method in one line naming the option and
what to give instead, before any model is loaded (README "Reliability").

Before: --out at an existing file or under a file printed a 40-49 line traceback after the
render; --method bogus said "run gesturebot build".
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from flows.cli import app
from tests.helpers import REPO_ROOT

runner = CliRunner()


@pytest.fixture
def a_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("GESTUREBOT_DATA", str(tmp_path / "data"))
    path = tmp_path / "notes.txt"
    path.write_text("keep me\n")
    return path


def _refused(args: list[str], *words: str) -> None:
    result = runner.invoke(app, ["synthesize", *args])
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    for word in words:
        assert word in result.output, result.output


def test_out_at_an_existing_file(a_file: Path) -> None:
    _refused(["--out", str(a_file), "--model", "none", "--clip", "c1"],
             f"--out {a_file}", "is a file, not a folder", "name a new or existing folder")
    assert a_file.read_text() == "keep me\n"


def test_out_under_a_file(a_file: Path) -> None:
    _refused(["--out", str(a_file / "sub" / "dir"), "--text", "hello"],
             f"{a_file} is a file, so no folder can be made under it")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_out_in_a_folder_that_is_not_writable(tmp_path: Path, a_file: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    _refused(["--out", str(locked / "new"), "--text", "hello"], "is not writable for you")


def test_unknown_method(a_file: Path, tmp_path: Path) -> None:
    _refused(["--out", str(tmp_path / "out"), "--model", "none", "--clip", "c1",
              "--method", "bogus"],
             "--method 'bogus' is not a normalisation method", "individual, global, vector")
    assert not (tmp_path / "out").exists()


def test_a_real_cli_process_prints_one_line_and_no_traceback(a_file: Path) -> None:
    env = {**os.environ, "GESTUREBOT_DATA": os.environ["GESTUREBOT_DATA"]}
    done = subprocess.run([sys.executable, "-m", "flows.cli", "synthesize", "--out", str(a_file),
                           "--text", "hello"], cwd=REPO_ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert f"error: --out {a_file}: is a file, not a folder" in done.stderr
    assert a_file.read_text() == "keep me\n"
