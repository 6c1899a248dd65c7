"""Which clips are kept: exactly two people (paper IV-B) and youtube-gesture-dataset quality.

Each rule looks at the frames where both people were tracked and yields the fraction of frames
that fail it for the worse of the two people; a clip is dropped by the first rule it breaks,
in this order, and that rule's reason goes into `clip_poses.drop_reason`:

* "unreadable": the clip's frames could not be decoded (the stage records the decode error);
* "too short": fewer than `min_frames` frames (one step of the models, paper V);
* "close-up of one person": every usable shot of the clip is a close-up of one person (the
  other is off camera: tasks/pose/layout.py); judged by the stage before these rules;
* "more than two people": a third person as big as the two (not a small background figure:
  `TrackingConfig.background_size_ratio`) in more than `max_third_person_fraction` of the
  frames (paper IV-B keeps clips with exactly two people; a counting pass looks for up to 4:
  tasks/pose/crowd.py);
* "not two people": both people tracked in fewer than `min_two_person_fraction` of the clip's
  frames (the paper discards clips without exactly two people);
* "person too small": shoulder width below `min_shoulder_width_px` source pixels (far shots);
* "back-facing": the left shoulder left of the right one on screen (a person facing the camera
  has the left shoulder on the image's right; youtube-gesture-dataset `is_skeleton_back`);
* "arms missing": a shoulder, elbow or wrist below `arm_visibility` (youtube-gesture-dataset
  `is_skeleton_missing`, head and arms);
* "still picture": the image barely changes across the clip (a photo or a freeze frame;
  youtube-gesture-dataset `is_picture`), measured on small grey thumbnails.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import ConfigError
from tasks.gesture.keypoints import landmark_index

MORE_THAN_TWO = "more than two people"
NOT_TWO_PEOPLE = "not two people"
TOO_SMALL = "person too small"
BACK_FACING = "back-facing"
ARMS_MISSING = "arms missing"
STILL_PICTURE = "still picture"
# Judged before the rules above: a clip with fewer frames than one step of the models (paper V:
# 10 frames) cannot give a sample; a clip whose frames could not be decoded has no poses at all.
TOO_SHORT = "too short"
UNREADABLE = "unreadable"
CLOSE_UP_ONE = "close-up of one person"
# Every reason this stage gives: a clip dropped for one of them is a candidate again on a rerun
# (its verdict depends on this stage's config), one dropped upstream is not.
POSE_DROP_REASONS: tuple[str, ...] = (
    UNREADABLE, TOO_SHORT, CLOSE_UP_ONE, MORE_THAN_TWO, NOT_TWO_PEOPLE, TOO_SMALL, BACK_FACING,
    ARMS_MISSING, STILL_PICTURE,
)

_LEFT_SHOULDER = landmark_index("left_shoulder")
_RIGHT_SHOULDER = landmark_index("right_shoulder")
_ARMS = tuple(
    landmark_index(f"{side}_{joint}")
    for side in ("left", "right") for joint in ("shoulder", "elbow", "wrist")
)


def _fraction(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ConfigError(f"{name} must lie in [0, 1], got {value}")


@dataclass(frozen=True)
class ClipFilterConfig:
    """Thresholds of the clip filters (fractions are of the clip's frames)."""

    # Fewer 25 fps frames than one step of the models (paper V: 10 frames) give no sample.
    min_frames: int = 10

    # Paper IV-B keeps clips with exactly two people; a few missed frames are tolerated.
    min_two_person_fraction: float = 0.9
    # A third person in more frames than this (a walk-on guest, a third panellist) drops the
    # clip; fewer are passing figures or spurious detections.
    max_third_person_fraction: float = 0.2
    # youtube-gesture-dataset uses a shoulder-width threshold in pixels of 720p TED videos;
    # ours is in the source video's pixels and suits 360p talk shows (two-shots: ~60-120 px).
    min_shoulder_width_px: float = 30.0
    max_small_fraction: float = 0.5
    max_back_facing_fraction: float = 0.3  # youtube-gesture-dataset: 0.3
    arm_visibility: float = 0.5
    max_arms_missing_fraction: float = 0.5  # youtube-gesture-dataset: 0.5
    # Mean absolute grey-level change (0-255) between thumbnails spread over the clip. Measured:
    # a still picture through H.264 0.001; a quiet Synth Show two-shot (people move in a small
    # part of the frame) 0.5-0.7. The threshold sits far from both.
    min_motion: float = 0.05

    def __post_init__(self) -> None:
        for name in ("min_two_person_fraction", "max_third_person_fraction", "max_small_fraction",
                     "max_back_facing_fraction", "arm_visibility", "max_arms_missing_fraction"):
            _fraction(name, getattr(self, name))
        if self.min_frames < 1:
            raise ConfigError(f"min_frames must be >= 1, got {self.min_frames}")
        if self.min_shoulder_width_px < 0:
            raise ConfigError(f"min_shoulder_width_px must be >= 0, got "
                              f"{self.min_shoulder_width_px}")
        if self.min_motion < 0:
            raise ConfigError(f"min_motion must be >= 0, got {self.min_motion}")


@dataclass(frozen=True)
class ClipVerdict:
    """Whether a clip is kept, why not, and the measures behind the decision."""

    kept: bool
    drop_reason: str | None
    two_person_fraction: float
    measures: dict[str, float]


def clip_motion(thumbnails: np.ndarray, samples: int = 5) -> float:
    """Mean absolute change between `samples` thumbnails spread evenly over the clip."""
    if len(thumbnails) < 2:
        return 0.0
    picks = np.unique(np.linspace(0, len(thumbnails) - 1, samples).round().astype(int))
    chosen = thumbnails[picks].astype(np.float32)  # (S, h, w)
    return float(np.abs(np.diff(chosen, axis=0)).mean())


def judge_clip(
    n_frames: int,
    landmarks: np.ndarray,
    visibility: np.ndarray,
    thumbnails: np.ndarray,
    frame_size: tuple[int, int],
    config: ClipFilterConfig,
    third_person_fraction: float = 0.0,
) -> ClipVerdict:
    """Verdict for one clip.

    n_frames: the clip's frames (25 fps) that were decoded.
    landmarks: (F, 2, 33, 2) host and guest 2D landmarks in the F frames with both people.
    visibility: (F, 2, 33). thumbnails: (n_frames, h, w) uint8 grey, in frame order.
    frame_size: (width, height) of the source video in pixels.
    third_person_fraction: fraction of the n_frames with a third person as big as the two.
    """
    both = int(landmarks.shape[0])
    fraction = both / n_frames if n_frames else 0.0
    measures: dict[str, float] = {"two_person_fraction": fraction,
                                  "third_person_fraction": third_person_fraction}

    def verdict(reason: str | None) -> ClipVerdict:
        return ClipVerdict(reason is None, reason, fraction, measures)

    if n_frames < config.min_frames:
        return verdict(TOO_SHORT)
    if third_person_fraction > config.max_third_person_fraction:
        return verdict(MORE_THAN_TWO)
    if both == 0 or fraction < config.min_two_person_fraction:
        return verdict(NOT_TWO_PEOPLE)

    width, height = frame_size
    pixels = landmarks * np.array([width, height], np.float32)  # (F, 2, 33, 2)
    shoulder_px = np.linalg.norm(pixels[:, :, _LEFT_SHOULDER] - pixels[:, :, _RIGHT_SHOULDER],
                                 axis=-1)  # (F, 2)
    measures["small_fraction"] = float((shoulder_px < config.min_shoulder_width_px)
                                       .mean(axis=0).max())
    if measures["small_fraction"] > config.max_small_fraction:
        return verdict(TOO_SMALL)

    back = landmarks[:, :, _LEFT_SHOULDER, 0] < landmarks[:, :, _RIGHT_SHOULDER, 0]  # (F, 2)
    measures["back_facing_fraction"] = float(back.mean(axis=0).max())
    if measures["back_facing_fraction"] > config.max_back_facing_fraction:
        return verdict(BACK_FACING)

    missing = (visibility[:, :, _ARMS] < config.arm_visibility).any(axis=-1)  # (F, 2)
    measures["arms_missing_fraction"] = float(missing.mean(axis=0).max())
    if measures["arms_missing_fraction"] > config.max_arms_missing_fraction:
        return verdict(ARMS_MISSING)

    measures["motion"] = clip_motion(thumbnails)
    if measures["motion"] < config.min_motion:
        return verdict(STILL_PICTURE)
    return verdict(None)
