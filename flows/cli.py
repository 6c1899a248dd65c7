"""The `gesturebot` command line: tables, queries, and the pipeline's entry points."""

from __future__ import annotations

import json
import os
import sys
from enum import StrEnum
from pathlib import Path
from typing import TextIO

import polars as pl
import pyarrow as pa
import typer

from flows import console
from flows.supervision import INTERRUPTED_EXIT, Interrupted
from storage_schemas import TABLES, io
from storage_schemas import query as sandbox
from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.settings import Settings, apply_offline_env

app = typer.Typer(
    help="gesturebot: conversational body gestures for avatars and robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def fail(message: str) -> None:
    """One clear line on stderr and a non-zero exit, no traceback."""
    console.error(message)
    raise typer.Exit(code=1)


def settings_from_env() -> Settings:
    apply_offline_env()
    return Settings.from_env()


@app.command()
def tables(
    schema: bool = typer.Option(True, "--schema/--no-schema", help="print each table's columns"),
) -> None:
    """List every table: rows, partitions and schema."""
    settings = settings_from_env()
    view = console.table(f"tables under {settings.data_root}", [
        ("table", {"no_wrap": True}), ("rows", {"justify": "right"}),
        ("partitions", {"justify": "right"}), ("version", {"justify": "right"}),
        ("partitioned by", {}), ("key", {})])
    for name, spec in TABLES.items():
        version = io.table_version(spec, settings)
        rows = io.scan(spec, settings).select(pl.len()).collect().item()
        console.add_row(view, name, rows, len(io.partitions(spec, settings)),
                        "-" if version is None else version,
                        "/".join(spec.partition_by) or "-", ", ".join(spec.primary_key))
    console.show(view)
    if not schema:
        return
    for name, spec in TABLES.items():
        console.say("\n", (name, "bold"), f": {spec.doc}")
        for column in spec.columns:
            null = "" if column.nullable else " not null"
            console.say(f"  {column.name}: {column.type}{null}")


class OutputFormat(StrEnum):
    table = "table"
    csv = "csv"
    json = "json"
    parquet = "parquet"


@app.command()
def query(
    sql: str = typer.Argument(
        ..., help="one read-only SELECT (DuckDB SQL); every table and view by its name"),
    format: OutputFormat = typer.Option(OutputFormat.table, "--format", "-f"),
    output: Path | None = typer.Option(None, "--output", "-o", help="write to FILE"),
    limit: int = typer.Option(50, help="rows shown in table format (files get all rows)"),
    memory_limit: str = typer.Option(
        sandbox.DEFAULT_MEMORY_LIMIT, "--memory-limit",
        help="DuckDB memory limit; a query needing more spills to disk, then fails cleanly"),
) -> None:
    """Run read-only SQL over all tables, e.g. `gesturebot query "select count(*) from poses"`.

    Only SELECT/WITH statements over the tables and views run; statements that write and
    functions that read files or URLs are refused (storage_schemas/query.py).
    """
    settings = settings_from_env()
    if format is OutputFormat.parquet and output is None:
        fail("--format parquet needs --output FILE")
    if format is OutputFormat.table and output is not None:
        fail("--output needs --format csv, json or parquet")
    if output is not None and output.is_dir():
        fail(f"--output {output} is a folder; give a file name")
    try:
        with sandbox.run_read_only(sql, settings, memory_limit=memory_limit) as batches:
            if format is OutputFormat.table:
                _print_table(batches, limit)
            elif output is None:
                _write_text(batches, format, sys.stdout)
            else:
                written = _write_file(batches, format, output)
                console.note(f"wrote {written} rows to {output}")
    except sandbox.QueryError as exc:
        fail(str(exc))


def _print_table(batches: sandbox.Result, limit: int) -> None:
    shown: list[pa.RecordBatch] = []
    rows, more = 0, False
    for batch in batches:
        if rows >= limit:
            more = more or batch.num_rows > 0
            break
        shown.append(batch.slice(0, limit - rows))
        more = batch.num_rows > limit - rows
        rows += min(batch.num_rows, limit - rows)
    frame = pl.from_arrow(pa.Table.from_batches(shown, schema=batches.schema))
    with pl.Config(tbl_rows=limit, tbl_cols=-1, fmt_str_lengths=60):
        console.say(str(frame))
    if more:
        console.note(f"(first {limit} rows shown: --limit N for more, or --format "
                     "csv|json|parquet for all)")


def _write_text(batches: sandbox.Result, format: OutputFormat, out: TextIO) -> int:
    """CSV (header once) or one JSON array of row objects, written batch by batch."""
    rows = 0
    first = True
    if format is OutputFormat.json:
        out.write("[")
    for batch in batches:
        frame = pl.from_arrow(pa.Table.from_batches([batch], schema=batches.schema))
        if format is OutputFormat.csv:
            if frame.height or first:
                out.write(_flatten_nested(frame).write_csv(include_header=first))
                first = False
        elif frame.height:
            lines = frame.write_ndjson().splitlines()
            out.write(("" if first else ",") + ",".join(lines))
            first = False
        rows += frame.height
    if format is OutputFormat.csv and first:  # no batch at all: still the header
        out.write(_flatten_nested(pl.from_arrow(batches.schema.empty_table())).write_csv())
    if format is OutputFormat.json:
        out.write("]\n")
    out.flush()
    return rows


def _write_file(batches: sandbox.Result, format: OutputFormat, output: Path) -> int:
    import pyarrow.parquet as pq

    try:
        if format is not OutputFormat.parquet:
            with output.open("w") as handle:
                return _write_text(batches, format, handle)
        rows = 0
        with pq.ParquetWriter(output, batches.schema) as writer:
            for batch in batches:
                writer.write_batch(batch)
                rows += batch.num_rows
        return rows
    except OSError as exc:
        fail(f"cannot write {output}: {exc.strerror or exc}")
        return 0


@app.command()
def synthesize(
    out: Path = typer.Option(..., "--out", help="folder for avatar video, timeline, report"),
    text: str | None = typer.Option(None, "--text", help="a sentence for the speaking model"),
    listen_to: str | None = typer.Option(
        None, "--listen-to", help="clip id: the listening model replies to its speaker"),
    sample: str | None = typer.Option(
        None, "--sample", help="a samples row: ground truth vs the model's prediction"),
    clip: str | None = typer.Option(None, "--clip", help="a clip's two people (ground truth)"),
    model: str = typer.Option(
        "champion", "--model", help="registry alias or version; 'none': ground truth only"),
    method: str = typer.Option("vector", help="normalisation of the rows when --model none"),
    key_every: int = typer.Option(10, help="Pepper key frames: 1 in N (paper: 10)"),
    gif: bool = typer.Option(False, "--gif", help="write a GIF instead of an mp4"),
    robot: str | None = typer.Option(
        None, "--robot", help="play on Pepper: tcp://host:9559 (needs gesturebot[robot])"),
) -> None:
    """Avatar video + Pepper timeline from a registered model (or ground truth from the tables)."""
    from tasks.motion import synthesize as synthesis
    from tasks.motion.pepper import NaoqiRobot, TimelineConfig

    settings = settings_from_env()
    scene = synthesis.build_scene(settings, text=text, listen_to=listen_to, sample=sample,
                                  clip=clip, model=model, method=method)
    config = synthesis.SynthesisConfig(timeline=TimelineConfig(key_every=key_every),
                                       video_format="gif" if gif else "mp4")
    result = synthesis.synthesize(scene, out, config, NaoqiRobot(robot) if robot else None)
    console.say(f"avatar: {result.video} ({result.n_frames} frames, "
                f"{result.render_fps:.0f} frames/s drawn)\ntimeline: {result.timeline}\n"
                f"report: {result.report}")
    for error in result.key_rate_errors:
        console.say(f"key frames 1/{error.key_every}: arm error vs every frame "
                    f"{error.mean_vs_full_rate:.2f} deg mean, {error.max_vs_full_rate:.1f} max")


def _flatten_nested(frame: pl.DataFrame) -> pl.DataFrame:
    """CSV has no lists: list/array columns become JSON arrays in one text cell."""
    nested = [c for c, t in frame.schema.items() if isinstance(t, pl.List | pl.Array)]
    if not nested:
        return frame
    return frame.with_columns(
        pl.Series(c, [None if v is None else json.dumps(v) for v in frame[c].to_list()],
                  dtype=pl.String)
        for c in nested
    )


# build / train / demo: flows/commands.py (they import Prefect only when run).
from flows.commands import register  # noqa: E402

register(app)


def main() -> None:
    try:
        app()
    except Interrupted as exc:
        console.error(exc)
        # Not sys.exit: that would wait for the interrupted tasks' threads to finish.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(INTERRUPTED_EXIT)
    except GesturebotError as exc:
        console.error(exc)
        sys.exit(1)
    except KeyboardInterrupt:  # Ctrl-C outside a flow run (start-up, a query)
        console.error("interrupted")
        sys.exit(INTERRUPTED_EXIT)


if __name__ == "__main__":
    main()
