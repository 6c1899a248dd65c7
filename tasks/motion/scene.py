"""What one synthesis shows (paper VI-A): motions side by side and the words being said."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import MAX_STEPS, N_KEYPOINTS, STEP_DIM
from tasks.gesture.normalize import GlobalStats
from tasks.gesture.packing import unpack_steps
from tasks.learning.served_model import frames_to_vectors
from tasks.motion.avatar import Word


@dataclass(frozen=True)
class Motion:
    """One body's motion: vector-normalised keypoints (T, 12, 3) in the paper's frame."""

    title: str
    vectors: np.ndarray
    lengths: np.ndarray | None = None  # (12,) bone lengths (m); None: DEFAULT_BONE_LENGTHS
    drives_robot: bool = False

    def __post_init__(self) -> None:
        v = np.asarray(self.vectors)
        if v.ndim != 3 or v.shape[1:] != (N_KEYPOINTS, 3) or v.shape[0] == 0:
            raise InputError(f"motion {self.title!r}: vectors must be (T, 12, 3) with T >= 1, "
                             f"got {v.shape}")


@dataclass(frozen=True)
class Scene:
    """What one synthesis shows: motions side by side and the words said (times from 0)."""

    name: str
    motions: tuple[Motion, ...]
    words: tuple[Word, ...] = ()

    @property
    def robot_motion(self) -> Motion:
        return next((m for m in self.motions if m.drives_robot), self.motions[0])

    @property
    def text(self) -> str:
        return " ".join(w.text for w in self.words)


def steps_to_vectors(steps: np.ndarray, mask: np.ndarray, method: str,
                     stats: GlobalStats | None = None) -> np.ndarray:
    """(7, 360) steps + mask -> (T, 12, 3) vectors, without the all-zero padding frames."""
    frames = unpack_steps(np.asarray(steps).reshape(MAX_STEPS, STEP_DIM), mask)
    present = np.abs(frames).sum(axis=1) > 0
    last = int(np.flatnonzero(present)[-1]) + 1 if present.any() else 0
    if last == 0:
        raise InputError("the steps hold no motion (every frame is zero padding)")
    return frames_to_vectors(frames[:last], method, stats)
