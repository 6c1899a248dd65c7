"""The paper's 12 upper-body keypoints (Hua et al., IV-C) and the tree used by vector normalisation.

Declared once; every index anywhere in the project is looked up by name
(``SKELETON.index("left_wrist")``), never written as a number (docs/architecture.md, rule 6).

The order follows the paper's Table IV (per keypoint vector): parents come before children, so a
single forward pass over the order can rebuild coordinates from vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    names: tuple[str, ...]
    parents: tuple[str | None, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.parents):
            raise ValueError("names and parents must have the same length")
        seen: set[str] = set()
        for name, parent in zip(self.names, self.parents, strict=True):
            if parent is not None and parent not in seen:
                raise ValueError(f"parent {parent!r} of {name!r} must come before it")
            seen.add(name)
        if sum(p is None for p in self.parents) != 1:
            raise ValueError("exactly one root keypoint expected")

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown keypoint {name!r}; known: {', '.join(self.names)}") from None

    @property
    def root(self) -> str:
        return self.names[self.parents.index(None)]

    @property
    def parent_indices(self) -> np.ndarray:
        """Parent index per keypoint, -1 for the root, as an int64 array of shape (12,)."""
        return np.array(
            [-1 if p is None else self.names.index(p) for p in self.parents], dtype=np.int64
        )

    @property
    def bones(self) -> tuple[tuple[str, str], ...]:
        """(parent, child) pairs in topological order."""
        return tuple(
            (p, n) for n, p in zip(self.names, self.parents, strict=True) if p is not None
        )

    def mirror_name(self, name: str) -> str:
        """left_* <-> right_*; central keypoints map to themselves."""
        if name.startswith("left_"):
            return "right_" + name.removeprefix("left_")
        if name.startswith("right_"):
            return "left_" + name.removeprefix("right_")
        return name

    @property
    def mirror_indices(self) -> np.ndarray:
        return np.array([self.index(self.mirror_name(n)) for n in self.names], dtype=np.int64)

    def vector_label(self, name: str) -> str:
        """Human label of a keypoint's vector as in the paper's Table IV ("chest → neck")."""
        parent = self.parents[self.index(name)]
        pretty = name.replace("_", " ")
        if parent is None:
            return f"{pretty} (the center)"
        return f"{parent.replace('_', ' ')} → {pretty}"


SKELETON = Skeleton(
    names=(
        "belly",
        "chest",
        "neck",
        "head_top",
        "left_shoulder",
        "left_elbow",
        "left_wrist",
        "right_shoulder",
        "right_elbow",
        "right_wrist",
        "left_hip",
        "right_hip",
    ),
    parents=(
        None,
        "belly",
        "chest",
        "neck",
        "chest",
        "left_shoulder",
        "left_elbow",
        "chest",
        "right_shoulder",
        "right_elbow",
        "belly",
        "belly",
    ),
)

N_KEYPOINTS = len(SKELETON)  # 12
FRAME_DIM = 3 * N_KEYPOINTS  # 36: one flattened 3x12 keypoint matrix (paper V)
FRAMES_PER_STEP = 10  # paper V: 10 frames at 25 fps ~ one word (0.4 s)
MAX_STEPS = 7  # paper VI-A: 7 LSTM units -> 7 words / 70 frames
STEP_DIM = FRAME_DIM * FRAMES_PER_STEP  # 360
WORD_DIM = 360  # Word2Vec vector size, equal to STEP_DIM by design (paper V)
FPS = 25.0  # the paper's frame rate; other rates are resampled
