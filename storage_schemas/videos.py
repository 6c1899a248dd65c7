"""videos: one row per source video of a show, downloaded or failed (with its reason)."""

import polars as pl
import pyarrow as pa

from storage_schemas.table import Column, TableSpec, rule

SOURCE_KINDS = ("youtube", "url", "local", "synth")
STATUSES = ("ok", "failed")

TABLE = TableSpec(
    name="videos",
    doc="Source videos: where they came from, the local media file, its hash and probe results.",
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)"),
        Column("video_id", pa.string(), doc="stable id: YouTube id, or a slug of the local file"),
        Column("source", pa.string(), doc="the manifest entry this video came from (url, path)"),
        Column("source_kind", pa.string(), choices=SOURCE_KINDS),
        Column("status", pa.string(), choices=STATUSES),
        Column("error", pa.string(), nullable=True, doc="why a failed video failed"),
        Column("title", pa.string(), nullable=True),
        Column("media_path", pa.string(), nullable=True, doc="local mp4 path"),
        Column("sha256", pa.string(), nullable=True, doc="content hash of the media file"),
        Column("size_bytes", pa.int64(), nullable=True, bounds=(0, None)),
        Column("duration_s", pa.float64(), nullable=True, bounds=(0, None)),
        Column("fps", pa.float64(), nullable=True, bounds=(0, None)),
        Column("width", pa.int32(), nullable=True, bounds=(0, None)),
        Column("height", pa.int32(), nullable=True, bounds=(0, None)),
        Column("has_audio", pa.bool_(), nullable=True),
        Column("captions_path", pa.string(), nullable=True),
        Column("captions_format", pa.string(), nullable=True, doc="json3 | vtt | srt | synth"),
        Column("info_path", pa.string(), nullable=True, doc="yt-dlp info json"),
        Column("attempts", pa.int32(), bounds=(0, None)),
        Column("ingested_at", pa.timestamp("us", tz="UTC")),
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
