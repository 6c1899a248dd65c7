"""Shot layout, first piece: find the seam of a split screen (two camera panels side by side).

A remote interview or a studio split shows each person in their own panel. The full-frame
detector then finds one of them at a time, so the stage must see the seam and run the estimator
per panel. A seam is a vertical line where the picture changes abruptly from top to bottom and
stays put through the shot: per column, the share of rows whose horizontal step there is large
(against that row's own typical step), averaged over the shot's thumbnails. A real two-shot has
no such column: edges of people and furniture are short, curved and move.

Not wired into the stage yet: `find_seam` is tested on its own (tests/tasks/pose/test_layout.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import ConfigError


@dataclass(frozen=True)
class SeamConfig:
    """Where a seam may lie and how clear it must be."""

    # the seam must lie in this band of the frame width (panels are roughly halves)
    band: tuple[float, float] = (0.3, 0.7)
    # a row "steps" at a column when its step there exceeds this multiple of the row's median
    step_ratio: float = 4.0
    # the share of rows (mean over the thumbnails) that must step at the seam column
    min_rows: float = 0.7

    def __post_init__(self) -> None:
        lo, hi = self.band
        if not 0 < lo < hi < 1:
            raise ConfigError(f"seam band must satisfy 0 < lo < hi < 1, got {self.band}")
        if self.step_ratio <= 1 or not 0 < self.min_rows <= 1:
            raise ConfigError(f"step_ratio must be > 1 and min_rows in (0, 1], got "
                              f"{self.step_ratio}, {self.min_rows}")


def seam_strength(thumbnails: np.ndarray, config: SeamConfig = SeamConfig()) -> np.ndarray:
    """(w - 1,) per column boundary: the share of rows that step there, mean over thumbnails.

    thumbnails: (T, h, w) uint8 grey frames of one shot.
    """
    grey = thumbnails.astype(np.float32)
    step = np.abs(np.diff(grey, axis=2))  # (T, h, w - 1)
    typical = np.median(step, axis=2, keepdims=True) + 2.0  # + 2 grey levels: flat rows
    return (step > config.step_ratio * typical).mean(axis=1).mean(axis=0)


def find_seam(thumbnails: np.ndarray, config: SeamConfig = SeamConfig()) -> float | None:
    """The x of a split screen's seam as a fraction of the width, or None (no split screen)."""
    if thumbnails.ndim != 3 or thumbnails.shape[0] == 0 or thumbnails.shape[2] < 8:
        return None
    strength = seam_strength(thumbnails, config)
    width = thumbnails.shape[2]
    lo, hi = (int(round(f * (width - 1))) for f in config.band)
    column = lo + int(np.argmax(strength[lo:hi]))
    if strength[column] < config.min_rows:
        return None
    return (column + 1) / width
