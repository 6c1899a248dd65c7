"""What a media file holds: duration, frame rate, frame size and whether it has audio (PyAV)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from storage_schemas.core.errors import InputError


@dataclass(frozen=True)
class Probe:
    duration_s: float | None
    fps: float | None
    width: int | None
    height: int | None
    has_audio: bool


def probe_media(path: str | Path) -> Probe:
    """Duration, frame rate, size and audio presence of a media file; InputError if unreadable."""
    import av

    try:
        with av.open(str(path)) as container:
            video = container.streams.video[0] if container.streams.video else None
            if video is None:
                raise InputError(f"{path}: has no video stream; give a video file")
            duration = (float(container.duration) / av.time_base if container.duration
                        else (float(video.duration * video.time_base) if video.duration
                              else None))
            rate = video.average_rate or video.guessed_rate
            return Probe(duration, float(rate) if rate else None,
                         video.codec_context.width or None, video.codec_context.height or None,
                         bool(container.streams.audio))
    except av.error.FFmpegError as exc:
        raise InputError(f"{path}: not a readable video file ({exc})") from None
