"""Factory data for the pose stage's unit tests: people as MediaPipe-shaped landmark arrays."""

from __future__ import annotations

import os

import numpy as np

from tasks.gesture.keypoints import N_LANDMARKS, landmark_index
from tasks.pose.batch import RangeJob, RangeResult
from tasks.pose.estimator import Detections
from tasks.pose.person_tracks import torso_sizes

LS, RS = landmark_index("left_shoulder"), landmark_index("right_shoulder")
LH, RH = landmark_index("left_hip"), landmark_index("right_hip")


def person(x: float, y: float = 0.5, width: float = 0.1, facing: bool = True,
           visibility: float = 0.9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One person's (33, 2) landmarks, (33, 3) world and (33,) visibility around (x, y)."""
    lm = np.tile(np.array([x, y], np.float32), (N_LANDMARKS, 1))
    half = width / 2 if facing else -width / 2  # facing the camera: left shoulder at larger x
    lm[LS] = (x + half, y - 0.1)
    lm[RS] = (x - half, y - 0.1)
    lm[LH] = (x + half * 0.6, y + 0.1)
    lm[RH] = (x - half * 0.6, y + 0.1)
    world = np.zeros((N_LANDMARKS, 3), np.float32)
    world[LS], world[RS] = (0.2, -0.5, 0.0), (-0.2, -0.5, 0.0)
    return lm, world, np.full(N_LANDMARKS, visibility, np.float32)


def frame(*people: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Detections:
    if not people:
        return Detections.empty()
    return Detections(np.stack([p[0] for p in people]), np.stack([p[1] for p in people]),
                      np.stack([p[2] for p in people]))


def fake_estimate(job: RangeJob) -> RangeResult:
    """A range estimator without a model: two people before 25 fps frame 100, one after.

    Host at x=0.3 (the left), guest at x=0.7; listed in alternating order (as MediaPipe may).
    """
    frames = np.arange(job.frames.first, job.frames.stop, dtype=np.int64)
    found = []
    for k in frames.tolist():
        wobble = 0.01 * np.sin(k / 5)
        host, guest = person(0.3 + wobble), person(0.7 - wobble)
        if k >= 100:
            found.append(frame(host))
        else:
            found.append(frame(host, guest) if k % 2 else frame(guest, host))
    rng = np.random.default_rng(int(job.frames.first))
    thumbnails = rng.integers(0, 255, (len(frames), 9, 16), dtype=np.uint8)
    return RangeResult(job, frames, found, thumbnails, 0.0, os.getpid())


def dying_estimate(job: RangeJob) -> RangeResult:
    """A worker that dies mid-job (killed, out of memory)."""
    os._exit(3)


def fake_estimate_failing_after(job: RangeJob) -> RangeResult:
    """fake_estimate, but a range starting in frames 50-99 cannot be decoded (a damaged stretch)."""
    from tasks.pose.decode import VideoDecodeError

    if 50 <= job.frames.first < 100:
        raise VideoDecodeError(f"{job.media_path}: decoding failed near frame 50")
    return fake_estimate(job)


CUTS = (30, 45)  # camera cuts of fake_estimate_with_cuts: shots [0, 30), [30, 45), [45, ...)


def fake_estimate_with_cuts(job: RangeJob) -> RangeResult:
    """fake_estimate with camera cuts at CUTS (the people stay where they are)."""
    from dataclasses import replace

    cuts = [c for c in CUTS if job.frames.first <= c < job.frames.stop]
    return replace(fake_estimate(job), cuts=np.asarray(cuts, np.int64))


def scaled(p: tuple[np.ndarray, np.ndarray, np.ndarray], factor: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A person `factor` times as big on screen (about its torso centre)."""
    lm = p[0]
    centre = lm[[LS, RS, LH, RH]].mean(axis=0)
    return (centre + (lm - centre) * factor).astype(np.float32), p[1], p[2]


def fake_estimate_crowd(job: RangeJob, third_size: float = 1.0) -> RangeResult:
    """Host and guest in every frame plus a third person of `third_size` x their size between
    them (listed first: detection order means nothing)."""
    frames = np.arange(job.frames.first, job.frames.stop, dtype=np.int64)
    found = [frame(scaled(person(0.5, y=0.45), third_size), person(0.25), person(0.75))
             for _ in frames.tolist()]
    rng = np.random.default_rng(int(job.frames.first))
    thumbnails = rng.integers(0, 255, (len(frames), 9, 16), dtype=np.uint8)
    return RangeResult(job, frames, found, thumbnails, 0.0, os.getpid())


def fake_estimate_background(job: RangeJob) -> RangeResult:
    """fake_estimate_crowd with a small background figure (0.3 x) instead of a third person."""
    return fake_estimate_crowd(job, third_size=0.3)


CLOSE_UP = (30, 60)  # fake_estimate_with_close_up: a close-up of the host in these frames


def fake_estimate_with_close_up(job: RangeJob) -> RangeResult:
    """fake_estimate with the camera cutting to a close-up of one person in CLOSE_UP."""
    from dataclasses import replace

    result = fake_estimate(job)
    found = [frame(person(0.5, width=0.35)) if CLOSE_UP[0] <= k < CLOSE_UP[1] else d
             for k, d in zip(result.frames.tolist(), result.detections, strict=True)]
    cuts = [c for c in CLOSE_UP if job.frames.first <= c < job.frames.stop]
    return replace(result, detections=found, cuts=np.asarray(cuts, np.int64))


def fake_estimate_split(job: RangeJob) -> RangeResult:
    """A split screen at x = 0.5 (every frame estimated per panel): host left, guest right."""
    from dataclasses import replace

    result = fake_estimate(job)
    found = [Detections.joined([frame(person(0.5, width=0.2)).in_frame(0, 320, 640, 1),
                                frame(person(0.45, width=0.2)).in_frame(320, 640, 640, 2)])
             for _ in result.frames]
    return replace(result, detections=found,
                   split=((int(job.frames.first), int(job.frames.stop), 0.5),))


def fake_estimate_inset(job: RangeJob) -> RangeResult:
    """A picture-in-picture: the host full size on the left, the guest in an inset bottom right
    (box x 0.7-1.0, y 0.5-1.0), every frame estimated as the inset and the frame around it."""
    from dataclasses import replace

    result = fake_estimate(job)
    found = [Detections.joined([frame(person(0.35, width=0.18)).in_frame(0, 640, 640, 0),
                                frame(person(0.5, width=0.4)).in_frame(
                                    448, 640, 640, 3, rows=(180, 360, 360))])
             for _ in result.frames]
    return replace(result, detections=found,
                   insets=((int(job.frames.first), int(job.frames.stop), (0.7, 0.5, 1.0, 1.0)),))


def fake_estimate_counted(job: RangeJob, third_size: float = 1.0, third_from: int = 0
                          ) -> RangeResult:
    """fake_estimate's two people (host and guest in every frame before 100), while the
    people-counting pass (tasks/pose/crowd.py) sees a third of `third_size` x their torso
    between them from frame `third_from` on, in the frames the job's CrowdConfig counts."""
    from dataclasses import replace

    result = fake_estimate(job)
    counted = []
    for k in result.frames.tolist():
        if not job.crowd.counted(k):
            continue
        people = [person(0.3), person(0.7)]
        if k >= third_from:
            people.append(scaled(person(0.5, y=0.45), third_size))
        counted.append((k, torso_sizes(frame(*people), 9 / 16)))
    return replace(result, crowd=tuple(counted))


def fake_estimate_counted_background(job: RangeJob) -> RangeResult:
    """fake_estimate_counted with a small background figure (0.3 x) instead of a third."""
    return fake_estimate_counted(job, third_size=0.3)


def fake_estimate_counted_late(job: RangeJob) -> RangeResult:
    """fake_estimate_counted with the third walking on at frame 60 (inside the second clip)."""
    return fake_estimate_counted(job, third_from=60)


MIRROR_OFF = range(10, 13)  # frames where fake_estimate_mirrored's mirror disagrees


def fake_estimate_mirrored(job: RangeJob) -> RangeResult:
    """fake_estimate with a mirrored pass (RangeJob.mirror) that sees the same people, except
    the host's right wrist 0.08 (0.8 shoulder widths) further right in frames MIRROR_OFF."""
    from dataclasses import replace

    from tasks.gesture.keypoints import landmark_index

    result = fake_estimate(job)
    if not job.mirror:
        return result
    wrist = landmark_index("right_wrist")
    mirrored = []
    for k, found in zip(result.frames.tolist(), result.detections, strict=True):
        landmarks = found.landmarks.copy()
        if k in MIRROR_OFF:
            host = int(np.argmin(landmarks[:, LS, 0]))
            landmarks[host, wrist, 0] += 0.08
        mirrored.append(Detections(landmarks, found.world, found.visibility))
    return replace(result, mirrored=mirrored)
