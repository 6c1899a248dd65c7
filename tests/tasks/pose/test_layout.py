"""The seam of a split screen, found on real photos; none in a real two-shot."""

from __future__ import annotations

import cv2
import numpy as np

from tasks.pose.batch import thumbnail
from tasks.pose.layout import find_seam
from tests.tasks.pose.media import astronaut_frame, basketball_frame


def _split(i: int, seam_x: int = 300) -> np.ndarray:
    """A remote interview: the astronaut's camera left of `seam_x`, basketball2 right of it."""
    left = cv2.resize(astronaut_frame(i, 640, 360)[:, 140:500], (seam_x, 360))
    right = cv2.resize(basketball_frame(i, 640, 360)[:, 320:], (640 - seam_x, 360))
    return np.concatenate([left, right], axis=1)


def test_the_seam_of_a_split_screen_is_found() -> None:
    thumbs = np.stack([thumbnail(_split(i)) for i in range(0, 40, 4)])
    seam = find_seam(thumbs)
    assert seam is not None and abs(seam - 300 / 640) < 2 / 160


def test_a_two_shot_has_no_seam() -> None:
    assert find_seam(np.stack([thumbnail(basketball_frame(i, 640, 360))
                               for i in range(0, 40, 4)])) is None
    assert find_seam(np.stack([thumbnail(astronaut_frame(i, 640, 360))
                               for i in range(0, 40, 4)])) is None
