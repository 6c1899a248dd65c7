"""The `gesturebot` command line: tables, queries, and the pipeline's entry points."""

from __future__ import annotations

import json
import os
import sys
from enum import StrEnum
from pathlib import Path

import polars as pl
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from storage_schemas import TABLES, docs, io, views
from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.settings import Settings, apply_offline_env

app = typer.Typer(
    help="gesturebot: conversational body gestures for avatars and robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
console = Console()
err = Console(stderr=True)


def fail(message: str) -> None:
    """One clear line on stderr and a non-zero exit, no traceback."""
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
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
    console.print(f"\n[bold]{escape(title)}[/]", highlight=False)
    view = Table()
    for name in header:
        view.add_column(name, overflow="fold")
    for row in rows:
        view.add_row(*(escape(c) for c in row))
    console.print(view)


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
        console.print("views: " + ", ".join(views.VIEW_SPECS) + " (gesturebot tables --columns)",
                      highlight=False, markup=False)


class OutputFormat(StrEnum):
    auto = "auto"
    table = "table"
    csv = "csv"
    markdown = "markdown"
    json = "json"
    parquet = "parquet"


@app.command()
def query(
    sql: str = typer.Argument(..., help="polars SQL; every table and view by its name"),
    format: OutputFormat = typer.Option(
        OutputFormat.auto, "--format", "-f",
        help="auto: a table on a terminal, CSV when piped or redirected"),
    output: Path | None = typer.Option(None, "--output", "-o", help="write to FILE"),
    limit: int = typer.Option(50, help="rows shown in table format (files get all rows)"),
) -> None:
    """Run SQL over all tables, e.g. `gesturebot query "select count(*) as n from poses"`."""
    settings = settings_from_env()
    # Each table is read at its current committed version: a build committing meanwhile is
    # not seen half-way. Views (clip_status) are derived from the same snapshots.
    frames = {name: _indexable(io.scan(spec, settings)) for name, spec in TABLES.items()}
    context = pl.SQLContext({**frames, **{name: _indexable(view(settings))
                                          for name, view in views.VIEWS.items()}})
    try:
        result = context.execute(sql, eager=True)
    except Exception as exc:  # polars raises several types for bad SQL; all become one line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        fail(f"query failed: {first} (tables: {', '.join(TABLES)}; views: "
             f"{', '.join(views.VIEWS)})")
        return
    if format is OutputFormat.parquet and output is None:
        fail("--format parquet needs --output FILE")
    if format is OutputFormat.auto:
        format = OutputFormat.table if output is None and _is_terminal() else OutputFormat.csv
    if format is OutputFormat.table:
        if output is not None:
            fail("--output needs --format csv, markdown, json or parquet")
        with pl.Config(tbl_rows=limit, tbl_cols=-1, fmt_str_lengths=60):
            console.print(str(result), highlight=False, soft_wrap=True)
        return
    if format is OutputFormat.csv:
        text = _flatten_nested(result).write_csv()
    elif format is OutputFormat.markdown:
        flat = _flatten_nested(result)
        text = _markdown(flat.columns, [["" if v is None else str(v) for v in row]
                                        for row in flat.iter_rows()])
    elif format is OutputFormat.json:
        text = result.write_json()
    else:
        result.write_parquet(output)
        err.print(f"wrote {result.height} rows to {output}")
        return
    if output is None:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
    else:
        output.write_text(text)
        err.print(f"wrote {result.height} rows to {output}")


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

    settings = settings_from_env()
    scene = build_scene(settings, text=text, listen_to=listen_to, sample=sample, clip=clip,
                        model=model, method=method)
    config = synthesis.SynthesisConfig(timeline=TimelineConfig(key_every=key_every),
                                       video_format="gif" if gif else "mp4")
    result = synthesis.synthesize(scene, out, config, NaoqiRobot(robot) if robot else None)
    console.print(f"avatar: {result.video} ({result.n_frames} frames, "
                  f"{result.render_fps:.0f} frames/s drawn)\ntimeline: {result.timeline}\n"
                  f"report: {result.report}", highlight=False)
    for error in result.key_rate_errors:
        console.print(f"key frames 1/{error.key_every}: arm error vs every frame "
                      f"{error.mean_vs_full_rate:.2f} deg mean, {error.max_vs_full_rate:.1f} max",
                      highlight=False)


def _indexable(frame: pl.LazyFrame) -> pl.LazyFrame:
    """Fixed-size arrays as lists, so SQL subscripts work: `keypoints_3d[3 * k + a + 1]`
    (1-based, as in every SQL dialect; polars SQL indexes lists only)."""
    arrays = {c: t.inner for c, t in frame.collect_schema().items() if isinstance(t, pl.Array)}
    return frame.with_columns(pl.col(c).cast(pl.List(inner)) for c, inner in arrays.items())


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
        app(args=hoist_data_root(sys.argv[1:]))
    except GesturebotError as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    main()
