"""Plausible bodies: frames whose 3D arms cannot be a real person's, flagged (paper IV-C, IV-D).

MediaPipe can be confidently wrong: it folds a resting forearm back up the upper arm, swaps or
jumps a limb for a few frames, all with visibility ~1, so the visibility rule keeps them. A
person's bones do not change length within a clip and joints do not teleport, so per person and
clip (3D keypoints in metres, the paper's frame) a frame is implausible when

* a bone (upper arms, forearms, shoulder width) differs from that person's median length in the
  clip by more than `max_bone_deviation` (relative);
* an elbow is folded shut (the angle between upper arm and forearm below `min_elbow_angle_deg`:
  the wrist lies back on the upper arm);
* an elbow or wrist lies more than `max_step_m` from the running median of its neighbours
  (a jump or a brief swap: talk-show gestures move a wrist < 0.1 m per 25 fps frame);
* in 2D (given the 2D keypoints), an elbow or wrist lies more than `max_step_2d` shoulder widths
  (the person's median in the clip) from the running median of its neighbours: most of the
  estimator's large 2D misplacements are flickers of 1-3 frames, which the 3D check, in metres
  of a depth the estimator is unsure of, misses;
* with the mirrored second opinion on (`mirror_check`: the stage also estimates every frame
  flipped left-right and maps the people back), an elbow or wrist lies more than
  `max_mirror_disagreement` shoulder widths from where the mirrored frame puts it. MediaPipe's
  detector and landmark model are not left-right symmetric, so a confident misplacement in the
  frame is rarely repeated in its mirror image; a steady one (held for many frames) is no
  flicker, but the mirror still disagrees.

Flagged frames stay in `poses` with `implausible=True` (so the evidence is kept); the
normalisation stage turns the flag into its own `Flag.IMPLAUSIBLE` bit, so they are never valid
training data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.skeleton import SKELETON

_I = SKELETON.index
BONES: tuple[tuple[str, str], ...] = (
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    ("left_shoulder", "right_shoulder"),
)
_ARM_JOINTS = tuple(_I(n) for n in ("left_elbow", "left_wrist", "right_elbow", "right_wrist"))


@dataclass(frozen=True)
class PlausibilityConfig:
    """When a frame's 3D body is implausible (see the module docstring)."""

    enabled: bool = True
    max_bone_deviation: float = 0.3
    min_elbow_angle_deg: float = 25.0
    max_step_m: float = 0.25
    jump_window: int = 7  # frames of the running median a jump is measured against
    # The 2D jump, in shoulder widths. Synth Show two-shot / split screen, 1024 frame-persons
    # each scored against the truth: 0.25 flags 40% / 34% of those with an elbow or wrist > 0.3
    # shoulder widths off and 1.8% / 1.2% of the others (0.3: 34% / 23%, 1.6% / 0.8%; 0.2:
    # 46% / 38%, 2.4% / 2.0%: over the 2% budget)
    max_step_2d: float = 0.25
    # The mirrored second opinion: a second landmarker on every frame flipped left-right
    # (about 45 ms more CPU per 640x360 frame, ~80% more than the stage without it), so off by
    # default. Synth Show plain / bench / split-screen episodes: recall 0.40 / 0.05 / 0.38 ->
    # 0.54 / 0.05 / 0.51 of the frame-persons > 0.3 shoulder widths off, false flags 1.8% / 0.7%
    # / 0.7% -> 2.0% / 0.7% / 0.7% at 0.5 (docs/design.md)
    mirror_check: bool = False
    max_mirror_disagreement: float = 0.5  # shoulder widths

    def __post_init__(self) -> None:
        if not 0 < self.max_bone_deviation < 10:
            raise ConfigError(f"max_bone_deviation must lie in (0, 10), got "
                              f"{self.max_bone_deviation}")
        if not 0 <= self.min_elbow_angle_deg < 180:
            raise ConfigError(f"min_elbow_angle_deg must lie in [0, 180), got "
                              f"{self.min_elbow_angle_deg}")
        if self.max_step_m <= 0:
            raise ConfigError(f"max_step_m must be > 0, got {self.max_step_m}")
        if self.max_step_2d <= 0:
            raise ConfigError(f"max_step_2d must be > 0, got {self.max_step_2d}")
        if self.max_mirror_disagreement <= 0:
            raise ConfigError(f"max_mirror_disagreement must be > 0, got "
                              f"{self.max_mirror_disagreement}")
        if self.jump_window < 3 or self.jump_window % 2 == 0:
            raise ConfigError(f"jump_window must be odd and >= 3, got {self.jump_window}")


def bone_lengths(keypoints: np.ndarray) -> np.ndarray:
    """(F, len(BONES)) lengths of the checked bones; keypoints (F, 12, 3)."""
    return np.stack([np.linalg.norm(keypoints[:, _I(b)] - keypoints[:, _I(a)], axis=-1)
                     for a, b in BONES], axis=1)


def elbow_angles_deg(keypoints: np.ndarray) -> np.ndarray:
    """(F, 2) left / right angle at the elbow between upper arm and forearm (180 = straight)."""
    out = []
    for side in ("left", "right"):
        upper = keypoints[:, _I(f"{side}_shoulder")] - keypoints[:, _I(f"{side}_elbow")]
        fore = keypoints[:, _I(f"{side}_wrist")] - keypoints[:, _I(f"{side}_elbow")]
        norm = np.linalg.norm(upper, axis=-1) * np.linalg.norm(fore, axis=-1)
        cos = (upper * fore).sum(-1) / np.maximum(norm, 1e-9)
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, axis=1)


def implausible_frames(keypoints: np.ndarray, frames: np.ndarray,
                       config: PlausibilityConfig = PlausibilityConfig(),
                       keypoints_2d: np.ndarray | None = None, aspect: float = 9 / 16,
                       mirrored_2d: np.ndarray | None = None) -> np.ndarray:
    """(F,) bool for one person's frames of one clip.

    keypoints: (F, 12, 3) metres (any fixed frame: only lengths, angles and steps are used);
    frames: (F,) increasing 25 fps indices of those frames; keypoints_2d: (F, 12, 2) the same
    frames in normalised image coordinates (None: no 2D check); aspect: frame height / width;
    mirrored_2d: (F, 12, 2) the same person as the mirrored pass saw them, mapped back (NaN
    where it did not find them; None: no mirror check).
    """
    n = len(keypoints)
    flagged = np.zeros(n, dtype=bool)
    if n == 0 or not config.enabled:
        return flagged
    lengths = bone_lengths(keypoints)
    median = np.median(lengths, axis=0)
    measured = median > 0.01  # a bone of ~0 length is degenerate data, flagged downstream
    deviation = np.abs(lengths[:, measured] / median[measured] - 1.0)
    flagged |= (deviation > config.max_bone_deviation).any(axis=1)
    flagged |= (elbow_angles_deg(keypoints) < config.min_elbow_angle_deg).any(axis=1)
    if n >= 3:
        from scipy.ndimage import median_filter

        joints = keypoints[:, _ARM_JOINTS]  # (F, 4, 3)
        # where the joint would be from its neighbours: a running median over `jump_window`
        # frames ignores a glitch of up to half the window
        smooth = median_filter(joints, size=(min(config.jump_window, n), 1, 1), mode="nearest")
        flagged |= (np.linalg.norm(joints - smooth, axis=-1) > config.max_step_m).any(axis=1)
        if keypoints_2d is not None:
            flagged |= jumps_2d(keypoints_2d, aspect, config)
    if keypoints_2d is not None and mirrored_2d is not None and config.mirror_check:
        flagged |= mirror_disagreements(keypoints_2d, mirrored_2d, aspect) \
            > config.max_mirror_disagreement
    return flagged


def _shoulder_width(points: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(points[:, _I("left_shoulder")]
                                          - points[:, _I("right_shoulder")], axis=-1)))


def mirror_disagreements(keypoints_2d: np.ndarray, mirrored_2d: np.ndarray, aspect: float
                         ) -> np.ndarray:
    """(F,) the largest distance of an elbow or wrist from the mirrored pass's, in shoulder
    widths (the person's median); 0 where the mirrored pass did not see the person (NaN)."""
    scale = np.array([1.0, aspect])
    points, mirrored = keypoints_2d * scale, mirrored_2d * scale
    width = _shoulder_width(points)
    if width <= 1e-6:
        return np.zeros(len(points))
    distance = np.linalg.norm(points[:, _ARM_JOINTS] - mirrored[:, _ARM_JOINTS], axis=-1)
    return np.nan_to_num(distance / width, nan=0.0).max(axis=1)


def jumps_2d(keypoints_2d: np.ndarray, aspect: float, config: PlausibilityConfig) -> np.ndarray:
    """(F,) bool: an elbow or wrist more than `max_step_2d` shoulder widths from the running
    median of its `jump_window` neighbouring frames; keypoints_2d (F, 12, 2) normalised."""
    from scipy.ndimage import median_filter

    points = keypoints_2d * np.array([1.0, aspect])  # one unit (frame widths) on both axes
    width = _shoulder_width(points)
    if width <= 1e-6:
        return np.zeros(len(points), dtype=bool)
    joints = points[:, _ARM_JOINTS]
    smooth = median_filter(joints, size=(min(config.jump_window, len(points)), 1, 1),
                           mode="nearest")
    return (np.linalg.norm(joints - smooth, axis=-1) / width > config.max_step_2d).any(axis=1)
