"""Id formats, defined once: how clip and sample ids are spelled from their parents' ids."""

from __future__ import annotations


def clip_id(video_id: str, index: int) -> str:
    """The id of a video's `index`-th speaker turn (0-based): `<video_id>-c0007`."""
    return f"{video_id}-c{index:04d}"


def sample_id(clip_id: str, start_frame: int) -> str:
    """The id of the training window that starts at `start_frame` of a clip: `<clip>-f000250`."""
    return f"{clip_id}-f{start_frame:06d}"
