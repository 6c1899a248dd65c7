"""Readers during rewrites: every read sees a committed version, whole (snapshot isolation).

A writer process rewrites one partition as fast as it can, alternating between two contents;
meanwhile this process reads the table 10,000 times (and runs `gesturebot query` on it). Each
read must succeed and see exactly one of the two contents of the rewritten partition plus the
untouched partition beside it: never an error, a half-written file, or both writers' rows.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.settings import Settings
from tests.helpers import REPO_ROOT
from tests.storage_schemas.factories import valid_rows

READS = 10_000

_REWRITER = textwrap.dedent("""
    import sys
    from storage_schemas import io
    from storage_schemas.core.settings import Settings
    from tests.storage_schemas.factories import valid_rows

    root = Settings(data_root=sys.argv[1])
    print("STARTED", flush=True)
    i = 0
    while True:
        n = 3 if i % 2 else 5
        rows = valid_rows("clips", n=n)
        for row in rows:
            row["video_id"], row["confidence"] = "busy", n / 10
        io.write_partition("clips", rows, root, show="synth", video_id="busy")
        i += 1
        if i % 20 == 0:
            print(i, flush=True)
""")


def _rows(video: str, n: int) -> list[dict]:
    rows = valid_rows("clips", n=n)
    for row in rows:
        row["video_id"] = video
        row["confidence"] = n / 10
    return rows


@pytest.mark.slow
def test_ten_thousand_reads_during_rewrites_all_see_a_whole_version(settings: Settings) -> None:
    from typer.testing import CliRunner

    from flows.cli import app

    io.write_partition("clips", _rows("busy", 5), settings, show="synth", video_id="busy")
    io.write_partition("clips", _rows("quiet", 4), settings, show="synth", video_id="quiet")
    writer = subprocess.Popen([sys.executable, "-c", _REWRITER, settings.data_root],
                              cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "STARTED"
        start_version = io.table_version("clips", settings)
        seen: dict[int, int] = {}
        started = time.perf_counter()
        for _ in range(READS):
            frame = io.read("clips", settings)
            busy = frame.filter(pl.col("video_id") == "busy")
            assert frame.filter(pl.col("video_id") == "quiet").height == 4
            assert busy.height in (3, 5), busy
            assert (busy["confidence"] == busy.height / 10).all()  # one version's rows only
            seen[busy.height] = seen.get(busy.height, 0) + 1
        read_s = time.perf_counter() - started
        env_runner = CliRunner()
        for _ in range(30):
            result = env_runner.invoke(
                app, ["query", "select video_id, count(*) as n from clips group by 1 "
                      "order by 1", "-f", "csv"], env={"GESTUREBOT_DATA": settings.data_root})
            assert result.exit_code == 0, result.output
            assert result.output.splitlines()[2] == "quiet,4"
            assert result.output.splitlines()[1] in ("busy,3", "busy,5")
        commits = io.table_version("clips", settings) - start_version
    finally:
        writer.kill()
        writer.wait(10)
    assert commits > 20, f"only {commits} rewrites happened during {READS} reads"
    assert set(seen) == {3, 5}, seen  # the reads really overlapped the rewrites
    print(f"{READS} reads in {read_s:.1f} s during {commits} commits: {seen}")
