"""Local (and generated) video files: hashed and probed where they lie, never copied."""

from __future__ import annotations

from pathlib import Path

from storage_schemas.core.errors import InputError
from tasks.core.caching import file_sha256
from tasks.sources.source import Source
from tasks.sources.video_rows import VideoRecord, failed_row, ok_row


def ingest_local(show: str, source: Source) -> VideoRecord:
    """The `videos` record of a local (or generated) file: `ok`, or `failed` with the reason."""
    media = Path(source.location)
    video_id = source.video_id or media.stem
    if not media.is_file():
        return failed_row(show, source, video_id, f"{media}: file not found")
    try:
        return ok_row(show, source, video_id, media, file_sha256(media), source.captions,
                      None, media.stem, attempts=1)
    except (InputError, OSError) as exc:
        return failed_row(show, source, video_id, str(exc))
