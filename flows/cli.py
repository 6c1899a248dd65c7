"""The `gesturebot` command line: tables, queries, and the pipeline's entry points."""

from __future__ import annotations

import json
import sys
from enum import StrEnum
from pathlib import Path

import polars as pl
import typer
from rich.console import Console
from rich.table import Table

from storage_schemas import TABLES, io, views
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


@app.command()
def tables(
    schema: bool = typer.Option(True, "--schema/--no-schema", help="print each table's columns"),
) -> None:
    """List every table: rows, partitions and schema."""
    settings = settings_from_env()
    view = Table(title=f"tables under {settings.data_root}")
    view.add_column("table", no_wrap=True)
    view.add_column("rows", justify="right")
    view.add_column("partitions", justify="right")
    view.add_column("version", justify="right")
    view.add_column("partitioned by")
    view.add_column("key")
    for name, spec in TABLES.items():
        version = io.table_version(spec, settings)
        rows = io.scan(spec, settings).select(pl.len()).collect().item()
        view.add_row(name, str(rows), str(len(io.partitions(spec, settings))),
                     "-" if version is None else str(version),
                     "/".join(spec.partition_by) or "-", ", ".join(spec.primary_key))
    console.print(view)
    if not schema:
        return
    for name, spec in TABLES.items():
        console.print(f"\n[bold]{name}[/]: {spec.doc}", highlight=False)
        for column in spec.columns:
            null = "" if column.nullable else " not null"
            console.print(f"  {column.name}: {column.type}{null}", highlight=False)


class OutputFormat(StrEnum):
    table = "table"
    csv = "csv"
    json = "json"
    parquet = "parquet"


@app.command()
def query(
    sql: str = typer.Argument(..., help="polars SQL; every table and view by its name"),
    format: OutputFormat = typer.Option(OutputFormat.table, "--format", "-f"),
    output: Path | None = typer.Option(None, "--output", "-o", help="write to FILE"),
    limit: int = typer.Option(50, help="rows shown in table format (files get all rows)"),
) -> None:
    """Run SQL over all tables, e.g. `gesturebot query "select count(*) as n from poses"`."""
    settings = settings_from_env()
    # Each table is read at its current committed version: a build committing meanwhile is
    # not seen half-way. Views (clip_status) are derived from the same snapshots.
    frames = {name: io.scan(spec, settings) for name, spec in TABLES.items()}
    context = pl.SQLContext({**frames, **{name: view(settings)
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
    if format is OutputFormat.table:
        if output is not None:
            fail("--output needs --format csv, json or parquet")
        with pl.Config(tbl_rows=limit, tbl_cols=-1, fmt_str_lengths=60):
            console.print(str(result), highlight=False, soft_wrap=True)
        return
    if format is OutputFormat.csv:
        text = _flatten_nested(result).write_csv()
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


def main() -> None:
    try:
        app()
    except GesturebotError as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    main()
