"""A source of a show: one video to fetch or ingest, or a collection that expands into videos."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Source:
    """One video to fetch or ingest, or a collection (playlist/channel/synth) that expands."""

    kind: str  # youtube | url | playlist | channel | local | synth
    location: str  # id, url, absolute file path, or "synth"
    video_id: str | None = None  # known before any network call for youtube/url/local
    captions: Path | None = None  # sidecar captions of a local file
    options: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    # Guests in this source's videos (a `[[sources]]` entry's `guests`, or a `synth` source's
    # own `guests` option); None: the show's `[show] guests`.
    guests: int | None = None

    @property
    def is_collection(self) -> bool:
        return self.kind in ("playlist", "channel", "synth")
