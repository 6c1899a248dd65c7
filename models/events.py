"""A gesture-event detector and event matching: did the right gesture come at the right time?

L, S_c and the distribution metrics (models/distribution.py) say how close a generated window
is to its truth and how it moves, not whether it contains the gesture that the words call for
(the paper's speaking model is meant to gesture *with* the words, Hua et al. V). Where the truth
records which gesture happened when (the Synth Show's grammar), a detector trained on true
motion can be applied to generated motion: a model that makes the right gesture at the right
moment is detected there, one that stands still is not.

- `EventDetector`: a window of frames (B, F, D) -> per-frame logits (B, F, K) of K gesture
  kinds, 1-D dilated convolutions over the frames and their first differences. It is trained
  on heat maps: per kind, a Gaussian bump (sd `sigma` frames) at each event's time.
- `detect`: the local maxima of a kind's probability above a threshold, at least `min_gap`
  frames apart (the stronger wins), over the window's valid frames.
- `match`: per kind, true and detected events paired one to one, nearest first, within
  `tolerance` frames; recall = paired / true, precision = paired / detected, timing error =
  the mean |time difference| of the pairs.

Pure torch and numpy (docs/architecture.md, rule 8): which events a window holds, training,
and logging live in `tasks/learning/gesture_events.py`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

# (kind index, frame) of one event in a window
Event = tuple[int, int]


@dataclass(frozen=True)
class DetectorConfig:
    """Sizes of the event detector; frame_dim and n_kinds come from the data."""

    frame_dim: int  # K x 3 = 36 coordinates per frame
    n_kinds: int  # gesture kinds detected
    channels: int = 64

    def __post_init__(self) -> None:
        for name in ("frame_dim", "n_kinds", "channels"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"DetectorConfig.{name} must be a positive integer, "
                                 f"got {value!r}")


class EventDetector(nn.Module):
    """Frames (B, F, D) -> per-frame logits (B, F, n_kinds).

    Each frame's input is its coordinates and their change since the previous frame (a
    gesture is a movement as much as a pose); dilations 1, 2, 4, 8 give every output a
    receptive field of 61 frames (2.4 s at 25 fps), about one gesture with its lead-in.
    """

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        layers: list[nn.Module] = []
        width = 2 * config.frame_dim
        for dilation in (1, 2, 4, 8):
            layers += [nn.Conv1d(width, c, kernel_size=5, padding=2 * dilation,
                                 dilation=dilation), nn.LeakyReLU(0.2)]
            width = c
        self.convs = nn.Sequential(*layers)
        self.head = nn.Conv1d(c, config.n_kinds, kernel_size=1)

    def forward(self, frames: Tensor) -> Tensor:
        velocity = torch.diff(frames, dim=1, prepend=frames[:, :1])  # (B, F, D)
        x = torch.cat([frames, velocity], dim=-1).transpose(1, 2)  # (B, 2D, F)
        return self.head(self.convs(x)).transpose(1, 2)  # (B, F, n_kinds)


def heat_maps(events: Sequence[Sequence[Event]], n_frames: int, n_kinds: int,
              sigma: float) -> Tensor:
    """Training targets (B, n_frames, n_kinds): per kind the max of Gaussian bumps (peak 1,
    sd `sigma` frames) at the window's events of that kind."""
    frames = torch.arange(n_frames, dtype=torch.float32)
    maps = torch.zeros(len(events), n_frames, n_kinds)
    for b, window in enumerate(events):
        for kind, frame in window:
            bump = torch.exp(-0.5 * ((frames - frame) / sigma) ** 2)
            maps[b, :, kind] = torch.maximum(maps[b, :, kind], bump)
    return maps


def masked_bce(logits: Tensor, targets: Tensor, frame_mask: Tensor) -> Tensor:
    """Binary cross-entropy over the valid frames (B, F) of every kind."""
    loss = nn.functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    weights = frame_mask.unsqueeze(-1).to(loss.dtype).expand_as(loss)
    return (loss * weights).sum() / weights.sum().clamp(min=1.0)


def detect(probabilities: np.ndarray, n_valid: int, threshold: float,
           min_gap: int) -> list[Event]:
    """Events of one window: (n_frames, n_kinds) probabilities -> (kind, frame) at local maxima
    above `threshold` among the first `n_valid` frames, strongest first, >= `min_gap` apart."""
    found: list[Event] = []
    p = probabilities[:n_valid]
    for kind in range(p.shape[1]):
        column = p[:, kind]
        padded = np.concatenate([[-np.inf], column, [-np.inf]])
        peaks = np.flatnonzero((column >= padded[:-2]) & (column > padded[2:])
                               & (column >= threshold))
        kept: list[int] = []
        for frame in sorted(peaks.tolist(), key=lambda f: -column[f]):
            if all(abs(frame - other) >= min_gap for other in kept):
                kept.append(frame)
        found += [(kind, frame) for frame in sorted(kept)]
    return found


@dataclass
class MatchCounts:
    """Per kind: true events, detected events, pairs within the tolerance, summed |error|."""

    true: np.ndarray
    found: np.ndarray
    paired: np.ndarray
    error_frames: np.ndarray

    @classmethod
    def zeros(cls, n_kinds: int) -> MatchCounts:
        return cls(*(np.zeros(n_kinds, dtype=np.int64) for _ in range(3)),
                   np.zeros(n_kinds, dtype=np.float64))

    def add(self, other: MatchCounts) -> None:
        self.true += other.true
        self.found += other.found
        self.paired += other.paired
        self.error_frames += other.error_frames


def match(true: Sequence[Event], found: Sequence[Event], n_kinds: int,
          tolerance: int) -> MatchCounts:
    """Pair true and detected events of the same kind one to one, closest pairs first, at most
    `tolerance` frames apart."""
    counts = MatchCounts.zeros(n_kinds)
    for kind in range(n_kinds):
        t = [f for k, f in true if k == kind]
        d = [f for k, f in found if k == kind]
        counts.true[kind], counts.found[kind] = len(t), len(d)
        pairs = sorted((abs(a - b), i, j) for i, a in enumerate(t) for j, b in enumerate(d)
                       if abs(a - b) <= tolerance)
        used_t: set[int] = set()
        used_d: set[int] = set()
        for gap, i, j in pairs:
            if i not in used_t and j not in used_d:
                used_t.add(i)
                used_d.add(j)
                counts.paired[kind] += 1
                counts.error_frames[kind] += gap
    return counts


@torch.inference_mode()
def probabilities(model: EventDetector, frames: Tensor, batch_size: int = 1024) -> np.ndarray:
    """Per-frame probabilities (B, F, n_kinds) of windows of frames (B, F, D)."""
    model.eval()
    return torch.cat([torch.sigmoid(model(frames[i:i + batch_size]))
                      for i in range(0, len(frames), batch_size)]).numpy()
