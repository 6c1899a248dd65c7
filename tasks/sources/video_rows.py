"""Rows of the `videos` table: a source that is usable (`ok`, with its probe) or `failed` (why).

Ingesting a source (download, a local file, a generated episode) gives a `VideoRecord`: its row,
built from the table declaration, with typed access to what the later stages read.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from storage_schemas.videos import FAILED, OK
from storage_schemas.videos import TABLE as VIDEOS
from tasks.audio.captions import caption_format
from tasks.sources.probe import probe_media
from tasks.sources.source import Source

# How each kind of manifest source is recorded in `videos.source_kind`.
SOURCE_KINDS = {"youtube": "youtube", "playlist": "youtube", "channel": "youtube",
                "url": "url", "local": "local", "synth": "synth"}


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


@dataclass(frozen=True, eq=False)
class VideoRecord(Mapping[str, Any]):
    """One source's outcome: its `videos` row (every declared column), read-only.

    The properties are what the pipeline reads; the mapping is the row `write_videos` stores.
    """

    row: Mapping[str, Any]

    def __post_init__(self) -> None:
        # Only rows built from the declaration: every column, nothing else, in declared order.
        object.__setattr__(self, "row", VIDEOS.row(**self.row))

    def __getitem__(self, column: str) -> Any:
        return self.row[column]

    def __iter__(self) -> Iterator[str]:
        return iter(self.row)

    def __len__(self) -> int:
        return len(self.row)

    @property
    def video_id(self) -> str:
        return str(self.row["video_id"])

    @property
    def source(self) -> str:
        return str(self.row["source"])

    @property
    def ok(self) -> bool:
        return self.row["status"] == OK

    @property
    def error(self) -> str | None:
        return self.row["error"]

    @property
    def media_path(self) -> str | None:
        return self.row["media_path"]

    @property
    def captions_path(self) -> str | None:
        return self.row["captions_path"]

    @property
    def captions_format(self) -> str | None:
        return self.row["captions_format"]

    def failed(self, reason: str) -> VideoRecord:
        """The same video recorded as failed, with `reason` (e.g. its audio could not be read)."""
        return VideoRecord({**self.row, "status": FAILED, "error": reason})


def failed_row(show: str, source: Source, video_id: str, error: str,
               attempts: int = 1) -> VideoRecord:
    """The record of a source that could not be used, and why."""
    return VideoRecord(VIDEOS.row(show=show, video_id=video_id, source=source.location,
                                  source_kind=SOURCE_KINDS[source.kind], status=FAILED,
                                  error=error, attempts=attempts, ingested_at=_now()))


def ok_row(show: str, source: Source, video_id: str, media: Path, sha256: str,
           captions: Path | None, info: Path | None, title: str | None,
           attempts: int) -> VideoRecord:
    """The record of a usable media file (probed here: raises InputError if unreadable)."""
    probe = probe_media(media)
    return VideoRecord(VIDEOS.row(
        show=show, video_id=video_id, source=source.location,
        source_kind=SOURCE_KINDS[source.kind], status=OK, title=title,
        media_path=str(media), sha256=sha256, size_bytes=media.stat().st_size,
        duration_s=probe.duration_s, fps=probe.fps, width=probe.width, height=probe.height,
        has_audio=probe.has_audio, captions_path=str(captions) if captions else None,
        captions_format=("synth" if source.kind == "synth" else caption_format(captions))
        if captions else None,
        info_path=str(info) if info else None, attempts=attempts, ingested_at=_now()))
