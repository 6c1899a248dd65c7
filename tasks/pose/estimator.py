"""Pose estimation behind a small interface: MediaPipe PoseLandmarker (VIDEO mode) and its config.

An estimator takes one RGB frame and its timestamp and returns every person found, as MediaPipe's
33 landmarks: 2D in normalised image coordinates, 3D world landmarks in metres (hip-centred,
MediaPipe axes; `tasks.gesture.keypoints` converts both to the paper's 12 keypoints) and visibility.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Protocol, Self

import numpy as np

from storage_schemas.core.errors import ConfigError, GesturebotError, InputError
from tasks.gesture.keypoints import MEDIAPIPE_LANDMARKS, N_LANDMARKS, landmark_index

# Landmarks that locate a person's body for de-duplication (head and torso, never the hands:
# two real people can hold their hands close, one person found twice has the same torso).
_BODY_LANDMARKS = tuple(
    landmark_index(n)
    for n in ("nose", "left_shoulder", "right_shoulder", "left_hip", "right_hip")
)
_SHOULDERS = (landmark_index("left_shoulder"), landmark_index("right_shoulder"))
_HIPS = (landmark_index("left_hip"), landmark_index("right_hip"))


def _mirror_name(name: str) -> str:
    for a, b in (("left", "right"), ("right", "left")):
        if a in name:
            return name.replace(a, b)
    return name


# Landmark i of a person in a left-right mirrored picture is landmark MIRROR[i] of the real
# person (a mirrored left wrist is the right wrist).
MIRROR = tuple(landmark_index(_mirror_name(n)) for n in MEDIAPIPE_LANDMARKS)


@dataclass(frozen=True)
class EstimatorConfig:
    """PoseLandmarker settings; the defaults find both people in basketball2.png."""

    # A user's official pose_landmarker_{full,heavy}.task; None = the offline bundle (bundle.py).
    model_path: str | None = None
    # The landmarker returns at most this many people per frame. 2 (the paper's two people): at
    # 3 or 4 MediaPipe 1.2.3 loses people it keeps at 2 (docs/design.md, measured); the "more
    # than two people" rule (filters.py) counts people in a pass of its own (crowd.py).
    num_poses: int = 2
    min_detection_confidence: float = 0.5
    min_presence_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    # Two detections whose head/torso landmarks lie closer than this (mean distance, in units
    # of the larger body's torso size) are one person found twice (seen at low thresholds).
    duplicate_distance: float = 0.3
    # Frames wider than this are downscaled before inference (the models see 224/256 px crops,
    # so 640 px keeps talk-show people sharp and halves the decode and copy cost of 720p).
    # None infers at the source resolution. Outputs are normalised, so this changes no units.
    inference_width: int | None = 640
    # Re-detect a lost person: where the tracking landmarker (VIDEO mode) returns fewer than
    # num_poses people, the frame also goes through a landmarker in IMAGE mode (the person
    # detector on every frame) and the people it finds besides the tracked ones are added.
    # VIDEO mode runs its detector again only once it has lost everyone: on a Synth Show
    # episode it tracked both people in 0-25% of two clips' frames, IMAGE mode found both in
    # 92-95% (docs/design.md).
    redetect: bool = True
    # After a re-detection that finds no one more, this many frames are not re-detected (a
    # one-person shot pays for a re-detection in 1 of every pause + 1 frames).
    redetect_pause: int = 5

    def __post_init__(self) -> None:
        if self.redetect_pause < 0:
            raise ConfigError(f"redetect_pause must be >= 0, got {self.redetect_pause}")
        if self.num_poses < 1:
            raise ConfigError(f"num_poses must be >= 1, got {self.num_poses}")
        for name in ("min_detection_confidence", "min_presence_confidence",
                     "min_tracking_confidence"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name} must lie in [0, 1], got {value}")
        if self.duplicate_distance < 0:
            raise ConfigError(f"duplicate_distance must be >= 0, got {self.duplicate_distance}")
        if self.inference_width is not None and self.inference_width < 64:
            raise ConfigError(f"inference_width must be >= 64 or None, got {self.inference_width}")


@dataclass(frozen=True)
class Detections:
    """The people found in one frame (P of them, in no particular order)."""

    landmarks: np.ndarray  # (P, 33, 2) float32, x / width and y / height
    world: np.ndarray  # (P, 33, 3) float32, metres, MediaPipe world axes
    visibility: np.ndarray  # (P, 33) float32 in [0, 1]
    # (P,) int8: where each person was found (index into storage_schemas.poses.PANELS:
    # 0 the full frame, 1 / 2 the left / right panel of a split screen); None = all full frame
    panel: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.landmarks.shape[0])

    @property
    def panels(self) -> np.ndarray:
        """(P,) int8 panel code of every person (0 = full frame)."""
        if self.panel is None:
            return np.zeros(self.count, np.int8)
        return self.panel

    @classmethod
    def empty(cls) -> Detections:
        return cls(
            np.zeros((0, N_LANDMARKS, 2), np.float32),
            np.zeros((0, N_LANDMARKS, 3), np.float32),
            np.zeros((0, N_LANDMARKS), np.float32),
        )

    def take(self, indices: list[int]) -> Detections:
        return Detections(self.landmarks[indices], self.world[indices], self.visibility[indices],
                          None if self.panel is None else self.panel[indices])

    def in_frame(self, x0: int, x1: int, width: int, code: int,
                 rows: tuple[int, int, int] | None = None) -> Detections:
        """People found in the panel of columns [x0, x1) of a `width` px frame (and rows
        [y0, y1) of a `height` px frame: rows = (y0, y1, height); None = every row), with their
        2D landmarks mapped to full-frame coordinates (the 3D world landmarks unchanged)."""
        landmarks = self.landmarks.copy()
        landmarks[..., 0] = (landmarks[..., 0] * (x1 - x0) + x0) / width
        if rows is not None:
            y0, y1, height = rows
            landmarks[..., 1] = (landmarks[..., 1] * (y1 - y0) + y0) / height
        return Detections(landmarks, self.world, self.visibility,
                          np.full(self.count, code, np.int8))

    def mirrored(self) -> Detections:
        """The people found in a left-right mirrored frame, as people of the frame itself: x to
        1 - x (2D) and to -x (world, whose x points to the image's right), left and right
        landmarks swapped. Its own inverse."""
        landmarks = self.landmarks[:, MIRROR].copy()
        landmarks[..., 0] = 1.0 - landmarks[..., 0]
        world = self.world[:, MIRROR].copy()
        world[..., 0] = -world[..., 0]
        return Detections(landmarks, world, self.visibility[:, MIRROR].copy(), self.panel)

    @classmethod
    def joined(cls, parts: list[Detections]) -> Detections:
        """The people of several panels of one frame, as one frame's detections."""
        if not parts:
            return cls.empty()
        return cls(np.concatenate([p.landmarks for p in parts]),
                   np.concatenate([p.world for p in parts]),
                   np.concatenate([p.visibility for p in parts]),
                   np.concatenate([p.panels for p in parts]))


class PoseEstimator(Protocol):
    """Anything that finds people in video frames; used as a context manager (always closed)."""

    def estimate(self, rgb: np.ndarray, timestamp_ms: int) -> Detections:
        """People in one RGB frame (H, W, 3) uint8; timestamps must strictly increase."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None,
        trace: TracebackType | None,
    ) -> None: ...


def _same_person(found: Detections, aspect: float, max_distance: float
                 ) -> Callable[[int, int], bool]:
    """`same(i, j)`: detections i and j are one person (their head and torso landmarks lie
    within `max_distance` torso lengths of each other, on average).

    aspect: frame height / width, so distances are measured in one unit on both axes.
    """
    scale = np.array([1.0, aspect], np.float32)
    body = found.landmarks[:, _BODY_LANDMARKS] * scale  # (P, 5, 2)
    shoulders = found.landmarks[:, _SHOULDERS].mean(axis=1) * scale  # (P, 2)
    hips = found.landmarks[:, _HIPS].mean(axis=1) * scale
    torso = np.linalg.norm(shoulders - hips, axis=-1)  # (P,)

    def same(i: int, j: int) -> bool:
        return bool(np.linalg.norm(body[i] - body[j], axis=-1).mean()
                    < max_distance * max(torso[i], torso[j], 1e-6))

    return same


def remove_duplicates(found: Detections, aspect: float, max_distance: float) -> Detections:
    """Drop detections of a person already found (keep the more visible one).

    aspect: frame height / width, so distances are measured in one unit on both axes.
    """
    if found.count < 2:
        return found
    same = _same_person(found, aspect, max_distance)
    order = np.argsort(-found.visibility[:, _BODY_LANDMARKS].mean(axis=1), kind="stable")
    kept: list[int] = []
    for i in order:
        if not any(same(int(i), j) for j in kept):
            kept.append(int(i))
    return found.take(sorted(kept))


def add_missing(tracked: Detections, found: Detections, aspect: float, max_distance: float,
                limit: int) -> Detections:
    """`tracked` plus the people of `found` that are none of them (the same test as
    remove_duplicates), up to `limit` people: a re-detection adds the lost, it never replaces
    a tracked person (whose landmarks the tracker smooths over time)."""
    if found.count == 0 or tracked.count >= limit:
        return tracked
    both = Detections.joined([tracked, found])
    same = _same_person(both, aspect, max_distance)
    kept = list(range(tracked.count))
    for i in range(tracked.count, both.count):
        if len(kept) >= limit:
            break
        if not any(same(i, j) for j in kept):
            kept.append(i)
    return tracked if len(kept) == tracked.count else both.take(kept)


def _resize_for_inference(rgb: np.ndarray, width: int | None) -> np.ndarray:
    if width is None or rgb.shape[1] <= width:
        return rgb
    import cv2

    height = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


class MediaPipePoseEstimator:
    """MediaPipe Tasks PoseLandmarker in VIDEO mode (tracks between frames, so it is fast).

    video=False: IMAGE mode, the person detector on every frame with no tracking between
    frames (slower; used to count the people in sampled frames, tasks/pose/crowd.py).
    """

    def __init__(self, config: EstimatorConfig, model_path: str | Path, video: bool = True
                 ) -> None:
        from mediapipe.tasks.python import BaseOptions, vision

        self.config = config
        self._video = video
        options = vision.PoseLandmarkerOptions(
            base_options=BaseOptions(model_asset_path=str(model_path)),
            running_mode=vision.RunningMode.VIDEO if video else vision.RunningMode.IMAGE,
            num_poses=config.num_poses,
            min_pose_detection_confidence=config.min_detection_confidence,
            min_pose_presence_confidence=config.min_presence_confidence,
            min_tracking_confidence=config.min_tracking_confidence,
        )
        try:
            self._landmarker = vision.PoseLandmarker.create_from_options(options)
        except (RuntimeError, ValueError) as exc:
            raise InputError(
                f"MediaPipe could not load the pose model {model_path}: {exc}; rebuild it with "
                "ensure_pose_bundle() or pass an official pose_landmarker .task"
            ) from None
        self._last_ms: int | None = None
        self._closed = False

    def estimate(self, rgb: np.ndarray, timestamp_ms: int) -> Detections:
        import mediapipe as mp

        if self._closed:
            # mediapipe 1.2.3 silently accepts frames after close(); make that a loud error
            raise GesturebotError("this pose estimator is closed: open a new one per clip")
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"frame must be RGB uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
        # VIDEO mode rejects a timestamp that does not increase (docs/design.md pitfall); say which.
        if self._last_ms is not None and timestamp_ms <= self._last_ms:
            raise InputError(
                f"timestamps must strictly increase: {timestamp_ms} ms after {self._last_ms} ms; "
                "use one estimator per clip and frames in time order"
            )
        self._last_ms = timestamp_ms
        small = np.ascontiguousarray(_resize_for_inference(rgb, self.config.inference_width))
        image = mp.Image(image_format=mp.ImageFormat.SRGB, data=small)
        result = (self._landmarker.detect_for_video(image, timestamp_ms) if self._video
                  else self._landmarker.detect(image))
        if not result.pose_landmarks:
            return Detections.empty()
        landmarks = np.array(
            [[(p.x, p.y) for p in pose] for pose in result.pose_landmarks], np.float32
        )
        world = np.array(
            [[(p.x, p.y, p.z) for p in pose] for pose in result.pose_world_landmarks], np.float32
        )
        visibility = np.array(
            [[p.visibility or 0.0 for p in pose] for pose in result.pose_landmarks], np.float32
        )
        found = Detections(landmarks, world, np.clip(visibility, 0.0, 1.0))
        return remove_duplicates(found, rgb.shape[0] / rgb.shape[1], self.config.duplicate_distance)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._landmarker.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.close()


def open_estimator(config: EstimatorConfig) -> MediaPipePoseEstimator:
    """The configured MediaPipe estimator (offline bundle unless config.model_path is set)."""
    from tasks.pose.bundle import ensure_pose_bundle

    return MediaPipePoseEstimator(config, ensure_pose_bundle(model_path=config.model_path))
