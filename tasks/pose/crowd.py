"""Counting the people in shot, for the "more than two people" rule (paper IV-B: two people).

The landmarker that tracks host and guest looks for 2 people (`EstimatorConfig.num_poses`): at
3-4 in VIDEO mode MediaPipe 1.2.3 loses people it keeps at 2 (its tracker follows fewer
people than it was asked for), so it can neither see a third person nor be asked to. The
count is therefore a second, separate pass: every `every_frames`-th frame goes through a
landmarker of its own in IMAGE mode (the person detector on every frame, no tracking) that
looks for up to `num_poses` people at a lower detection threshold. It only counts: the two
people's poses still come from the tracking pass.

Measured on a Synth Show episode with a walk-on guest seated between and behind the two
(`third_person=True`, 640x360, 120 sampled frames): IMAGE mode at 4 poses and confidence 0.3
found all three in 39 of the 40 frames with the walk-on (0.5: 20 of 40; VIDEO mode at 4
poses: 0 of 40, it lost one of the two instead) and never more than two in the 80 frames
without, nor in 120 frames of a plain two-shot.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import ConfigError
from tasks.pose.estimator import EstimatorConfig


@dataclass(frozen=True)
class CrowdConfig:
    """How often and how the stage counts the people in shot (tasks/pose/crowd.py)."""

    enabled: bool = True
    # Counted frames: those whose 25 fps index in the video is a multiple of this (5: 5 per
    # second, about 13 ms of CPU per frame of the clip at 640x360 on top of the tracking pass).
    every_frames: int = 5
    # People the counting landmarker looks for (the rule needs 3; 4 leaves room for a crowd).
    num_poses: int = 4
    # Detection threshold of the counting landmarker (lower than the tracking pass's 0.5: a
    # person seated behind the two, partly hidden, scores 0.3-0.5).
    min_detection_confidence: float = 0.3

    def __post_init__(self) -> None:
        if self.every_frames < 1:
            raise ConfigError(f"every_frames must be >= 1, got {self.every_frames}")
        if self.num_poses < 3:
            raise ConfigError(f"num_poses must be >= 3 to see a third person, got "
                              f"{self.num_poses}")
        if not 0.0 <= self.min_detection_confidence <= 1.0:
            raise ConfigError(f"min_detection_confidence must lie in [0, 1], got "
                              f"{self.min_detection_confidence}")

    def counted(self, frame: int) -> bool:
        """Whether 25 fps frame `frame` of the video is counted."""
        return self.enabled and frame % self.every_frames == 0

    def estimator(self, tracking: EstimatorConfig) -> EstimatorConfig:
        """The counting landmarker's settings: the tracking pass's, with more people and a
        lower detection threshold."""
        return dataclasses.replace(tracking, num_poses=self.num_poses,
                                   min_detection_confidence=self.min_detection_confidence)


def crowded_fraction(counted: list[tuple[int, np.ndarray]], usable: set[int],
                     reference: float, ratio: float) -> float:
    """Of the counted frames in `usable`, the share with three or more people as big as the two.

    counted: (frame, (P,) torso sizes in frame widths) per counted frame; reference: the
    host's and guest's median torso; ratio: a person below ratio x reference is a background
    figure (audience, passers-by) and does not count.
    """
    sizes = [s for frame, s in counted if frame in usable]
    if not sizes or reference <= 0:
        return 0.0
    return sum(int((s >= ratio * reference).sum()) >= 3 for s in sizes) / len(sizes)
