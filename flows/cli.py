"""The `gesturebot` command line: tables, queries, and the pipeline's entry points."""

from __future__ import annotations

import gc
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
from storage_schemas import TABLES, docs, io, views
from storage_schemas import query as sandbox
from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.settings import Settings, apply_offline_env
from storage_schemas.core.vocab import METHODS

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


@app.callback()
def options(
    data_root: str | None = typer.Option(
        None, "--data-root", help="data root for this command: a folder or s3://bucket/prefix "
        "(default: $GESTUREBOT_DATA, else ./data)"),
) -> None:
    """gesturebot: conversational body gestures for avatars and robots."""
    if data_root:
        # The one environment variable every stage, flow and worker process reads the data
        # root from (storage_schemas.core.settings.Settings.from_env): set for this command.
        os.environ["GESTUREBOT_DATA"] = data_root


def _is_terminal() -> bool:
    return sys.stdout.isatty()


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def print_table(title: str, header: list[str], rows: list[list[str]]) -> None:
    """A rich table on a terminal; Markdown when stdout is a pipe or a file (never squeezed)."""
    if not _is_terminal():
        sys.stdout.write(f"## {title}\n\n{_markdown(header, rows)}\n")
        return
    console.say("\n", (title, "bold"))
    view = console.table("", [(name, {"overflow": "fold"}) for name in header])
    for row in rows:
        console.add_row(view, *row)
    console.show(view)


@app.command()
def tables(
    schema: bool = typer.Option(True, "--schema/--no-schema", help="print each table's columns"),
    columns: bool = typer.Option(
        False, "--columns", help="every column of every table and view: type, unit, meaning"),
    name: str | None = typer.Argument(None, help="only this table or view"),
) -> None:
    """List every table: rows, partitions, version and schema (--columns: meanings and units)."""
    if columns:
        try:
            documented = docs.column_docs(name)
        except KeyError as exc:
            fail(str(exc.args[0]))
            return
        for relation in dict.fromkeys(d.relation for d in documented):
            spec = TABLES.get(relation) or views.VIEW_SPECS[relation]
            kind = "table" if relation in TABLES else "view"
            print_table(f"{relation} ({kind}): {spec.doc}",
                        ["column", "type", "unit", "null", "meaning"],
                        [[d.name, d.type, d.unit, "yes" if d.nullable else "", d.meaning]
                         for d in documented if d.relation == relation])
        return
    settings = settings_from_env()
    rows = []
    for table, spec in TABLES.items():
        if name is not None and table != name:
            continue
        version = io.table_version(spec, settings)
        count = io.scan(spec, settings).select(pl.len()).collect().item()
        rows.append([table, str(count), str(len(io.partitions(spec, settings))),
                     "-" if version is None else str(version),
                     "/".join(spec.partition_by) or "-", ", ".join(spec.primary_key)])
    if name is not None and not rows:
        fail(f"unknown table {name!r}; known tables: {', '.join(TABLES)}")
    print_table(f"tables under {settings.data_root}",
                ["table", "rows", "partitions", "version", "partitioned by", "key"], rows)
    if not schema:
        return
    for table, spec in TABLES.items():
        if name is not None and table != name:
            continue
        print_table(f"{table}: {spec.doc}", ["column", "type", "unit", "null"],
                    [[c.name, docs.type_name(c), c.unit or "", "yes" if c.nullable else ""]
                     for c in spec.columns])
    if name is None:
        console.say("views: " + ", ".join(views.VIEW_SPECS) + " (gesturebot tables --columns)")


class OutputFormat(StrEnum):
    auto = "auto"
    table = "table"
    csv = "csv"
    markdown = "markdown"
    json = "json"
    parquet = "parquet"


@app.command()
def query(
    sql: str = typer.Argument(
        ..., help="one read-only SELECT (DuckDB SQL); every table and view by its name"),
    format: OutputFormat = typer.Option(
        OutputFormat.auto, "--format", "-f",
        help="auto: a table on a terminal, CSV when piped or redirected"),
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
    if format is OutputFormat.auto:
        format = OutputFormat.table if output is None and _is_terminal() else OutputFormat.csv
    if format is OutputFormat.table and output is not None:
        fail("--output needs --format csv, markdown, json or parquet")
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
    """CSV (header once), Markdown, or one JSON array of row objects, batch by batch."""
    rows = 0
    first = True
    if format is OutputFormat.json:
        out.write("[")
    for batch in batches:
        frame = pl.from_arrow(pa.Table.from_batches([batch], schema=batches.schema))
        if format is OutputFormat.markdown:
            flat = _flatten_nested(frame)
            text = _markdown(flat.columns, [["" if v is None else str(v) for v in row]
                                            for row in flat.iter_rows()])
            out.write(text if first else text.split("\n", 2)[2])  # the header once
            first = False
        elif format is OutputFormat.csv:
            if frame.height or first:
                out.write(_flatten_nested(frame).write_csv(include_header=first))
                first = False
        elif frame.height:
            lines = frame.write_ndjson().splitlines()
            out.write(("" if first else ",") + ",".join(lines))
            first = False
        rows += frame.height
    if first and format in (OutputFormat.csv, OutputFormat.markdown):  # no rows: the header
        empty = _flatten_nested(pl.from_arrow(batches.schema.empty_table()))
        out.write(empty.write_csv() if format is OutputFormat.csv else
                  _markdown(empty.columns, []))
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
    from tasks.motion.scenes import build_scene
    from tasks.pepper import NaoqiRobot, TimelineConfig

    # cheap checks first: a typo must not cost a model load and a render
    if method not in METHODS:
        fail(f"--method {method!r} is not a normalisation method: use one of "
             f"{', '.join(METHODS)} (paper III-B; `vector` is the paper's)")
    problem = unwritable_folder(out)
    if problem:
        fail(f"--out {out}: {problem}")
    settings = settings_from_env()
    scene = build_scene(settings, text=text, listen_to=listen_to, sample=sample, clip=clip,
                        model=model, method=method)
    config = synthesis.SynthesisConfig(timeline=TimelineConfig(key_every=key_every),
                                       video_format="gif" if gif else "mp4")
    result = synthesis.synthesize(scene, out, config, NaoqiRobot(robot) if robot else None)
    console.say(f"avatar: {result.video} ({result.n_frames} frames, "
                f"{result.render_fps:.0f} frames/s drawn)\ntimeline: {result.timeline}\n"
                f"report: {result.report}")
    for error in result.key_rate_errors:
        console.say(f"key frames 1/{error.key_every}: arm error vs every frame "
                    f"{error.mean_vs_full_rate:.2f} deg mean, {error.max_vs_full_rate:.1f} max")


def unwritable_folder(path: Path) -> str | None:
    """Why `path` cannot be (made into) a folder we write in, in words; None when it can.

    Nothing is created: the folder is made only once there is something to write.
    """
    if path.exists():
        if not path.is_dir():
            return "is a file, not a folder: name a new or existing folder"
        if not os.access(path, os.W_OK | os.X_OK):
            return "this folder is not writable for you: name another one"
        return None
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return (f"{parent} is a file, so no folder can be made under it: "
                "name a folder elsewhere")
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot create it: {parent} is not writable for you; name another folder"
    return None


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
from flows.serve import register as register_serve  # noqa: E402

register(app)
register_serve(app)


def hoist_data_root(argv: list[str]) -> list[str]:
    """`--data-root X` may follow the command (`gesturebot query ... --data-root X`): it is the
    app-wide option, so move it in front of the command where typer expects it."""
    rest, front, i = [], [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--data-root" and i + 1 < len(argv):
            front += argv[i:i + 2]
            i += 2
            continue
        if arg.startswith("--data-root="):
            front.append(arg)
        else:
            rest.append(arg)
        i += 1
    return [*front, *rest]


def main() -> None:
    try:
        _run_app()
    finally:
        # The command is done: keep the interpreter's last garbage collection from walking the
        # millions of objects Prefect, polars and friends leave behind (1-2 s on a busy box).
        # Frozen objects are still freed when the process ends.
        gc.freeze()


def _run_app() -> None:
    try:
        app(args=hoist_data_root(sys.argv[1:]))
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
