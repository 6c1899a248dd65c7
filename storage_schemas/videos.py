"""videos: one row per source video of a show, downloaded or failed (with its reason)."""

import polars as pl
import pyarrow as pa

from storage_schemas.table import NO_UNIT, Column, TableSpec, rule

SOURCE_KINDS = ("youtube", "url", "local", "synth")
OK = "ok"  # media downloaded (or found) and probed
FAILED = "failed"  # see `error`
STATUSES = (OK, FAILED)

TABLE = TableSpec(
    name="videos",
    doc="Source videos: where they came from, the local media file, its hash and probe results.",
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="stable id: YouTube id, or a slug of the local file",
               unit=NO_UNIT),
        Column("source", pa.string(), doc="the manifest entry this video came from (url, path)",
               unit=NO_UNIT),
        Column("source_kind", pa.string(), choices=SOURCE_KINDS,
               doc="kind of manifest source: youtube | url | local | synth", unit=NO_UNIT),
        Column("status", pa.string(), choices=STATUSES,
               doc="ok: media downloaded/probed; failed: see `error`", unit=NO_UNIT),
        Column("error", pa.string(), nullable=True, doc="why a failed video failed",
               unit=NO_UNIT),
        Column("title", pa.string(), nullable=True, doc="title from the source (yt-dlp info)",
               unit=NO_UNIT),
        Column("media_path", pa.string(), nullable=True,
               doc="media file, relative to the data root", unit=NO_UNIT),
        Column("sha256", pa.string(), nullable=True, doc="content hash of the media file (hex)",
               unit=NO_UNIT),
        Column("size_bytes", pa.int64(), nullable=True, bounds=(0, None),
               doc="size of the media file", unit="bytes"),
        Column("duration_s", pa.float64(), nullable=True, bounds=(0, None),
               doc="duration of the media (probe)", unit="s"),
        Column("fps", pa.float64(), nullable=True, bounds=(0, None),
               doc="video frame rate (probe); poses are resampled to 25 fps", unit="frames/s"),
        Column("width", pa.int32(), nullable=True, bounds=(0, None),
               doc="video frame width", unit="px"),
        Column("height", pa.int32(), nullable=True, bounds=(0, None),
               doc="video frame height", unit="px"),
        Column("has_audio", pa.bool_(), nullable=True, doc="the media has an audio stream",
               unit=NO_UNIT),
        Column("captions_path", pa.string(), nullable=True,
               doc="captions file, relative to the data root", unit=NO_UNIT),
        Column("captions_format", pa.string(), nullable=True, doc="json3 | vtt | srt | synth",
               unit=NO_UNIT),
        Column("info_path", pa.string(), nullable=True,
               doc="yt-dlp info json, relative to the data root", unit=NO_UNIT),
        Column("attempts", pa.int32(), bounds=(0, None),
               doc="fetch attempts the last download made (retries included)", unit="count"),
        Column("ingested_at", pa.timestamp("us", tz="UTC"), doc="when this row was written",
               unit="UTC time"),
    ),
    primary_key=("show", "video_id"),
    partition_by=("show",),
    extra_invariants=(
        rule(
            "ok_has_media",
            "a video with status 'ok' must have media_path and sha256",
            (pl.col("status") != "ok")
            | (pl.col("media_path").is_not_null() & pl.col("sha256").is_not_null()),
            ("status", "media_path", "sha256"),
        ),
        rule(
            "failed_has_error",
            "a video with status 'failed' must say why in `error`",
            (pl.col("status") != "failed") | pl.col("error").is_not_null(),
            ("status", "error"),
        ),
    ),
)
