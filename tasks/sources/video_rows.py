"""Rows of the `videos` table: a source that is usable (`ok`, with its probe) or `failed` (why)."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from storage_schemas.videos import TABLE as VIDEOS
from tasks.audio.captions import caption_format
from tasks.sources.probe import probe_media
from tasks.sources.source import Source

# How each kind of manifest source is recorded in `videos.source_kind`.
SOURCE_KINDS = {"youtube": "youtube", "playlist": "youtube", "channel": "youtube",
                "url": "url", "local": "local", "synth": "synth"}


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def failed_row(show: str, source: Source, video_id: str, error: str,
               attempts: int = 1) -> dict[str, Any]:
    """A `videos` row recording a source that could not be used, and why."""
    return VIDEOS.row(show=show, video_id=video_id, source=source.location,
                      source_kind=SOURCE_KINDS[source.kind], status="failed", error=error,
                      attempts=attempts, ingested_at=_now())


def ok_row(show: str, source: Source, video_id: str, media: Path, sha256: str,
           captions: Path | None, info: Path | None, title: str | None,
           attempts: int) -> dict[str, Any]:
    """A `videos` row for a usable media file (probed here: raises InputError if unreadable)."""
    probe = probe_media(media)
    return VIDEOS.row(
        show=show, video_id=video_id, source=source.location,
        source_kind=SOURCE_KINDS[source.kind], status="ok", title=title,
        media_path=str(media), sha256=sha256, size_bytes=media.stat().st_size,
        duration_s=probe.duration_s, fps=probe.fps, width=probe.width, height=probe.height,
        has_audio=probe.has_audio, captions_path=str(captions) if captions else None,
        captions_format=("synth" if source.kind == "synth" else caption_format(captions))
        if captions else None,
        info_path=str(info) if info else None, attempts=attempts, ingested_at=_now())
