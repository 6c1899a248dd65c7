"""Shot boundaries inside a clip: camera cuts found with PySceneDetect, frames grouped by shot.

A talk show cuts between cameras (two-shot, close-ups, the audience) many times a minute, and
the speaker stage's clips follow voices, not cameras. A track, a clip's kept frames or a training
window that straddles a cut joins two unrelated views of the people, so the pose stage cuts each
clip at every camera cut first (youtube-gesture-dataset also splits its videos into shots before
anything else) and tracks, judges and writes each shot on its own (paper IV-B: clips are
continuous views of the two people).

Detection is PySceneDetect's `ContentDetector` (the field's usual tool: the mean change of hue,
saturation and luminance between consecutive frames above a threshold), run on small colour
thumbnails of the frames the pose stage decodes anyway, so cut detection costs no extra decode.
The detector's own minimum scene length is 1 frame: a cut right at the start of a range must be
found, and pieces too short to use are dropped here (`min_shot_frames`), with their count.
`scenedetect-headless` is the package: the same library built against `opencv-python-headless`
(plain `scenedetect` pulls `opencv-python`, which would shadow the headless OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.skeleton import FPS

SHOT_THUMBNAIL_WIDTH = 160  # PySceneDetect downscales 640 px frames to ~256 px; 160 px is enough


@dataclass(frozen=True)
class ShotConfig:
    """Camera-cut detection (PySceneDetect ContentDetector) and what a usable shot is."""

    detect_cuts: bool = True
    # ContentDetector's threshold on the mean HSV change (0-255 scale); 27 is its default.
    threshold: float = 27.0
    # A piece of a clip between cuts (or a cut and the clip's edge) with fewer frames than one
    # step of the models (paper V: 10 frames) cannot give a sample: its frames are not written.
    min_shot_frames: int = 10

    def __post_init__(self) -> None:
        if not 0 < self.threshold <= 255:
            raise ConfigError(f"shot threshold must lie in (0, 255], got {self.threshold}")
        if self.min_shot_frames < 1:
            raise ConfigError(f"min_shot_frames must be >= 1, got {self.min_shot_frames}")


class CutDetector:
    """Feeds consecutive frames (25 fps indices) to PySceneDetect; collects where shots start."""

    def __init__(self, config: ShotConfig) -> None:
        from scenedetect.detectors import ContentDetector

        self._detector = ContentDetector(threshold=config.threshold, min_scene_len=1)
        self._last: int | None = None
        self.cuts: list[int] = []

    def add(self, frame: int, small_rgb: np.ndarray) -> None:
        """One frame (a small RGB thumbnail); frames must come in increasing order."""
        from scenedetect.common import FrameTimecode

        if self._last is not None and frame <= self._last:
            raise ConfigError(f"frames must increase: {frame} after {self._last}")
        self._last = frame
        bgr = np.ascontiguousarray(small_rgb[:, :, ::-1])  # PySceneDetect takes OpenCV BGR
        found = self._detector.process_frame(FrameTimecode(frame, FPS), bgr)
        self.cuts.extend(int(c.frame_num) for c in found)

    def finish(self) -> list[int]:
        """Every frame where a new shot starts (sorted, unique)."""
        if self._last is not None:
            from scenedetect.common import FrameTimecode

            found = self._detector.post_process(FrameTimecode(self._last, FPS))
            self.cuts.extend(int(c.frame_num) for c in found)
        return sorted(set(self.cuts))


def shot_index(frames: np.ndarray, cuts: np.ndarray) -> np.ndarray:
    """(T,) int32: for each frame, how many cuts lie at or before it (0 = the clip's first shot).

    frames: (T,) increasing 25 fps indices of one clip; cuts: frames where a shot starts.
    """
    cuts = np.unique(np.asarray(cuts, dtype=np.int64))
    if len(frames):
        cuts = cuts[cuts > frames[0]]  # a cut at the clip's first frame starts nothing new
    return np.searchsorted(cuts, frames, side="right").astype(np.int32)


def shot_runs(shot: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [a, b) of equal shot index (positions into the clip's frames)."""
    if len(shot) == 0:
        return []
    edges = np.flatnonzero(np.diff(shot)) + 1
    bounds = [0, *edges.tolist(), len(shot)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))
