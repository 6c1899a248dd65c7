"""Decode only the frames a clip needs, resampled to the paper's 25 fps (nearest source frame).

Frame k of a video is the instant k / 25 s. For each k in a clip the source frame nearest in time
is taken: a 30 or 50 fps video skips frames (never converted to RGB), a 24 fps video repeats one
now and then. Decoding starts from the keyframe before the clip (one seek per clip), not from the
start of the file.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import FPS


class VideoDecodeError(InputError):
    """A video could not be opened or decoded (missing, truncated, not a video)."""


@dataclass(frozen=True)
class FrameRange:
    """25 fps frame indices [first, stop) of one video."""

    first: int
    stop: int

    def __post_init__(self) -> None:
        if not 0 <= self.first <= self.stop:
            raise InputError(f"frame range [{self.first}, {self.stop}) is not a valid range")

    @classmethod
    def of_span(cls, start_s: float, end_s: float) -> FrameRange:
        """The 25 fps frames whose instants lie in [start_s, end_s)."""
        first = max(0, math.ceil(start_s * FPS - 1e-6))
        stop = max(first, math.ceil(end_s * FPS - 1e-6))
        return cls(first, stop)

    def __len__(self) -> int:
        return self.stop - self.first

    def split(self, max_frames: int) -> list[FrameRange]:
        """Consecutive pieces of at most `max_frames` frames (for parallel workers)."""
        return [FrameRange(lo, min(lo + max_frames, self.stop))
                for lo in range(self.first, self.stop, max_frames)]


@dataclass(frozen=True)
class VideoProbe:
    """What the container says about a video's first video stream."""

    width: int
    height: int
    duration_s: float | None  # None when neither the stream nor the container knows it

    @property
    def n_frames(self) -> int | None:
        """25 fps frames whose instants fall inside the video (None: duration unknown)."""
        return None if self.duration_s is None else len(FrameRange.of_span(0.0, self.duration_s))


def probe_video(media_path: str) -> VideoProbe:
    """Size and duration of a video; VideoDecodeError when it cannot be opened."""
    import av

    try:
        with av.open(media_path) as container:
            if not container.streams.video:
                raise VideoDecodeError(f"{media_path} has no video stream")
            stream = container.streams.video[0]
            duration = None
            if stream.duration is not None and stream.time_base is not None:
                duration = float(stream.duration * stream.time_base)
            elif container.duration is not None:
                duration = container.duration / av.time_base
            return VideoProbe(int(stream.codec_context.width), int(stream.codec_context.height),
                              duration)
    except (OSError, av.FFmpegError) as exc:
        raise VideoDecodeError(f"cannot open video {media_path}: {exc}") from None


def probe_size(media_path: str) -> tuple[int, int]:
    """(width, height) in pixels of a video's first video stream."""
    probe = probe_video(media_path)
    return probe.width, probe.height


def _size_for(width: int, height: int, max_width: int | None) -> tuple[int, int]:
    if max_width is None or width <= max_width:
        return width, height
    # even sizes: swscale's fast paths and yuv420 chroma both want them
    return max_width - max_width % 2, max(2, round(height * max_width / width / 2) * 2)


def sample_frames(
    media_path: str, frames: FrameRange, max_width: int | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (25 fps frame index, RGB uint8 (H, W, 3)) for every index in `frames`.

    max_width: scale wider frames down while converting (in swscale, cheaper than a resize).
    Indices past the end of the video are not yielded.
    """
    import av

    if len(frames) == 0:
        return
    try:
        container = av.open(media_path)
    except (OSError, av.FFmpegError) as exc:
        raise VideoDecodeError(f"cannot open video {media_path}: {exc}") from None
    with container:
        if not container.streams.video:
            raise VideoDecodeError(f"{media_path} has no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"  # frame + slice threads inside libavcodec
        rate = float(stream.average_rate or stream.guessed_rate or FPS)
        half_period = 0.5 / rate
        width, height = _size_for(stream.codec_context.width, stream.codec_context.height,
                                  max_width)
        start_s = frames.first / FPS
        if start_s > 0 and stream.time_base is not None:
            # seek lands on the keyframe at or before the target; decoding runs forward from it
            container.seek(max(0, int((start_s - 1.0) / stream.time_base)), stream=stream,
                           backward=True, any_frame=False)
        target = frames.first
        previous = None  # (time, frame) of the last decoded frame not yet passed
        try:
            for frame in container.decode(stream):
                if frame.time is None:
                    continue
                if previous is not None:
                    # targets nearer to the previous frame than to this one take the previous
                    midpoint = 0.5 * (previous[0] + frame.time)
                    rgb = None
                    while target < frames.stop and target / FPS < midpoint:
                        if target / FPS >= previous[0] - half_period:
                            if rgb is None:
                                rgb = previous[1].to_ndarray(
                                    format="rgb24", width=width, height=height)
                            yield target, rgb
                        target += 1
                if target >= frames.stop:
                    return
                previous = (frame.time, frame)
        except av.FFmpegError as exc:
            raise VideoDecodeError(f"decoding {media_path} failed near frame {target}: {exc}") \
                from None
        if previous is not None:
            last = previous[1].to_ndarray(format="rgb24", width=width, height=height)
            while target < frames.stop and target / FPS < previous[0] + half_period:
                yield target, last
                target += 1
