"""Shot layout: two-shot, split screen (two camera panels side by side) or one-person close-up.

Paper IV-B keeps clips that show both people. Talk shows frame them in more than one way, and
each needs its own handling before tracking (`stage.judge_and_rows`):

* two-shot: both people in one camera's picture: the estimator runs on the full frame;
* split screen (a remote interview, a studio split): one person per panel. The full-frame
  detector finds one of them at a time, so the estimator runs per panel (one landmarker per
  panel) and the landmarks are mapped back to full-frame image coordinates; `poses.panel` says
  which panel each person came from (3D world landmarks are per person and need no mapping);
* close-up: one person fills the picture (the other is off camera): such a shot cannot show
  both people, its frames are left out, and a clip with nothing else is dropped as
  "close-up of one person".

A remote interview or a studio split shows each person in their own panel. The full-frame
detector then finds one of them at a time, so the stage must see the seam and run the estimator
per panel. A seam is a vertical line where the picture changes abruptly from top to bottom and
stays put through the shot: per column, the share of rows whose horizontal step there is large
(against that row's own typical step), averaged over the shot's thumbnails. A real two-shot has
no such column: edges of people and furniture are short, curved and move.

The seam is looked for in every shot (between camera cuts, tasks/pose/shots.py) on the grey
thumbnails the stage keeps anyway; a shot with a seam is estimated again per panel (so a split
screen costs about three times the inference of a two-shot; a two-shot costs nothing extra).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from storage_schemas.core.errors import ConfigError
from storage_schemas.poses import PANEL_FULL, PANEL_INSET, PANEL_LEFT, PANEL_RIGHT, PANELS

TWO_SHOT = "two-shot"
SPLIT_SCREEN = "split screen"
CLOSE_UP = "close-up"
PICTURE_IN_PICTURE = "picture-in-picture"
# Panel codes carried by Detections.panel (index into storage_schemas.poses.PANELS).
FULL, LEFT, RIGHT, INSET = (PANELS.index(p) for p in (PANEL_FULL, PANEL_LEFT, PANEL_RIGHT,
                                                      PANEL_INSET))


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


@dataclass(frozen=True)
class InsetConfig:
    """Where a picture-in-picture inset may lie and how clear its two inner edges must be."""

    # the inset's inner edges lie this far into the frame (fractions of width / height)
    band: tuple[float, float] = (0.5, 0.9)
    step_ratio: float = 4.0
    # share of the inset's rows (columns) that must step at its inner vertical (horizontal) edge
    min_edge: float = 0.55
    # ... and at most this share of the rows (columns) beyond the inset (else: a split screen)
    max_outside: float = 0.3


def _steps(thumbnails: np.ndarray, axis: int, ratio: float) -> np.ndarray:
    """Mean over thumbnails of 'steps sharply here' along `axis` (2: columns, 1: rows)."""
    grey = thumbnails.astype(np.float32)
    step = np.abs(np.diff(grey, axis=axis))
    typical = np.median(step, axis=axis, keepdims=True) + 2.0
    return (step > ratio * typical).mean(axis=0)


def find_inset(thumbnails: np.ndarray, config: InsetConfig = InsetConfig()
               ) -> tuple[float, float, float, float] | None:
    """A picture-in-picture inset in a corner: (x0, y0, x1, y1) as fractions, or None.

    The inset's inner vertical edge steps in the rows the inset covers and not above (below)
    it; its inner horizontal edge steps in the columns it covers and not beside them. Each of
    the four corners is tried; the clearest inset wins.
    """
    if thumbnails.ndim != 3 or thumbnails.shape[0] == 0 or min(thumbnails.shape[1:]) < 8:
        return None
    vertical = _steps(thumbnails, 2, config.step_ratio)  # (h, w - 1): edge right of column c
    horizontal = _steps(thumbnails, 1, config.step_ratio)  # (h - 1, w): edge below row r
    h, w = thumbnails.shape[1:]
    best, best_score = None, 0.0
    for flip_x in (False, True):
        for flip_y in (False, True):
            v = vertical[::-1 if flip_y else 1, ::-1 if flip_x else 1]
            hz = horizontal[::-1 if flip_y else 1, ::-1 if flip_x else 1]
            # in the flipped picture the inset sits bottom-right: columns > c, rows > r
            cs = range(int(config.band[0] * (w - 1)), int(config.band[1] * (w - 1)))
            rs = range(int(config.band[0] * (h - 1)), int(config.band[1] * (h - 1)))
            for c in cs:
                column = v[:, c]
                for r in rs:
                    inner_v = float(column[r + 1:].mean())
                    if inner_v < config.min_edge or float(column[:r].mean()) > config.max_outside:
                        continue
                    row = hz[r, :]
                    inner_h = float(row[c + 1:].mean())
                    if inner_h < config.min_edge or float(row[:c].mean()) > config.max_outside:
                        continue
                    score = inner_v + inner_h
                    if score > best_score:
                        x0, y0 = (c + 1) / w, (r + 1) / h
                        box = (x0, y0, 1.0, 1.0)
                        if flip_x:
                            box = (0.0, box[1], 1.0 - x0, box[3])
                        if flip_y:
                            box = (box[0], 0.0, box[2], 1.0 - y0)
                        best, best_score = box, score
    return best


@dataclass(frozen=True)
class LayoutConfig:
    """Shot layout detection: split screens (estimated per panel) and one-person close-ups."""

    detect: bool = True
    seam: SeamConfig = field(default_factory=SeamConfig)
    inset: InsetConfig = field(default_factory=InsetConfig)
    # thumbnails of a shot the seam is looked for in (spread evenly over the shot)
    seam_samples: int = 10
    # A split screen whose full-frame pass already found a person on each side of the seam in
    # this share of its frames keeps those detections (tagged with their panel by the side of
    # the seam their torso is on) instead of estimating each panel again (3x the inference).
    full_frame_enough: float = 0.95
    # A shot in which one person (no second one) has shoulders at least this wide, as a
    # fraction of the frame width, in most frames is a close-up. Measured on the Synth Show's
    # truth: two-shots 0.09-0.11, a split-screen panel's person 0.13, close-ups 0.18-0.25; the
    # astronaut photo (one person filling the height of a 640x360 frame) 0.16-0.17.
    closeup_shoulder_width: float = 0.175

    def __post_init__(self) -> None:
        if not 0 < self.full_frame_enough <= 1:
            raise ConfigError(f"full_frame_enough must lie in (0, 1], got "
                              f"{self.full_frame_enough}")
        if self.seam_samples < 1:
            raise ConfigError(f"seam_samples must be >= 1, got {self.seam_samples}")
        if not 0 < self.closeup_shoulder_width <= 1:
            raise ConfigError(f"closeup_shoulder_width must lie in (0, 1] frame widths, got "
                              f"{self.closeup_shoulder_width}")


def shot_seam(thumbnails: np.ndarray, config: LayoutConfig) -> float | None:
    """The seam of one shot (its thumbnails, in order), from `seam_samples` spread over it."""
    if len(thumbnails) == 0:
        return None
    picks = np.unique(np.linspace(0, len(thumbnails) - 1, config.seam_samples).round()
                      .astype(int))
    return find_seam(thumbnails[picks], config.seam)


def shot_inset(thumbnails: np.ndarray, config: LayoutConfig
               ) -> tuple[float, float, float, float] | None:
    """The picture-in-picture inset of one shot, from `seam_samples` thumbnails spread over it."""
    if len(thumbnails) == 0:
        return None
    picks = np.unique(np.linspace(0, len(thumbnails) - 1, config.seam_samples).round()
                      .astype(int))
    return find_inset(thumbnails[picks], config.inset)


def panel_bounds(width: int, seam: float) -> tuple[tuple[int, int], tuple[int, int]]:
    """Pixel columns [x0, x1) of the left and right panel of a `width` px frame."""
    x = min(max(int(round(seam * width)), 1), width - 1)
    return (0, x), (x, width)


def is_close_up(shoulder_widths: list[np.ndarray], config: LayoutConfig) -> bool:
    """A shot is a close-up when, in most of its frames, exactly one person is found and that
    person's shoulders span at least `closeup_shoulder_width` of the frame.

    shoulder_widths: per frame, (P,) shoulder widths in frame widths of the people found.
    """
    if not shoulder_widths:
        return False
    single_big = [len(w) == 1 and float(w[0]) >= config.closeup_shoulder_width
                  for w in shoulder_widths]
    return sum(single_big) * 2 > len(shoulder_widths)

