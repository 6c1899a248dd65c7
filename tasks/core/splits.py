"""Train/val/test split by VIDEO from a stable hash of the video id (no leakage between splits).

The split of a video depends only on its id and the ratios, so adding videos to a show never
moves an existing video to another split.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SplitConfig:
    """Fractions of videos per split; `salt` lets a user draw a different, still stable, split."""

    train: float = 0.8
    val: float = 0.1
    test: float = 0.1
    salt: str = "gesturebot-v1"

    def __post_init__(self) -> None:
        parts = (self.train, self.val, self.test)
        if any(p < 0 for p in parts) or abs(sum(parts) - 1.0) > 1e-9:
            raise ValueError(f"split fractions must be >= 0 and sum to 1, got {parts}")


def split_position(video_id: str, salt: str = SplitConfig.salt) -> float:
    """A uniform number in [0, 1) derived from the video id alone."""
    digest = hashlib.sha256(f"{salt}:{video_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64


def split_of(video_id: str, config: SplitConfig = SplitConfig()) -> str:
    """'train', 'val' or 'test' for a video."""
    position = split_position(video_id, config.salt)
    if position < config.train:
        return "train"
    if position < config.train + config.val:
        return "val"
    return "test"


def videos_needed(config: SplitConfig = SplitConfig(), confidence: float = 0.9) -> int:
    """Videos a show needs so that validation and test both get one with `confidence`.

    Each video lands in a split independently (its id's hash), so with n videos the chance that
    the smaller of val/test stays empty is (1 - fraction)^n, for either of the two.
    """
    smallest = min(f for f in (config.val, config.test) if f > 0) if config.val or \
        config.test else 1.0
    if smallest >= 1.0:
        return 1
    return max(3, math.ceil(math.log((1 - confidence) / 2) / math.log(1 - smallest)))
