"""Run the pose estimator over frame ranges of a video: decode overlapped with inference, and one
landmarker per worker process so both cores work (the landmarker itself uses about one core).

Each range gets a fresh landmarker, so results do not depend on how ranges are spread over
workers (VIDEO mode carries tracking state from frame to frame). This module imports no Prefect,
so spawned workers start quickly.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from multiprocessing.context import BaseContext
from typing import TypeVar

import numpy as np

from storage_schemas.core.skeleton import FPS
from tasks.core.processes import owned_pool
from tasks.pose.crowd import CrowdConfig
from tasks.pose.decode import FrameRange, VideoDecodeError, sample_frames
from tasks.pose.estimator import (
    Detections,
    EstimatorConfig,
    MediaPipePoseEstimator,
    PoseEstimator,
    add_missing,
)
from tasks.pose.layout import (
    FULL,
    INSET,
    LEFT,
    RIGHT,
    LayoutConfig,
    panel_bounds,
    shot_inset,
    shot_seam,
)
from tasks.pose.native_log import filtered_native_stderr
from tasks.pose.shots import SHOT_THUMBNAIL_WIDTH, CutDetector, ShotConfig

T = TypeVar("T")

THUMBNAIL_WIDTH = 160  # grey thumbnails for the still-picture filter
PREFETCH_FRAMES = 8


@dataclass(frozen=True)
class RangeJob:
    """One unit of work: frames [first, stop) of a video through one landmarker."""

    media_path: str
    frames: FrameRange
    estimator: EstimatorConfig
    model_path: str
    shots: ShotConfig = ShotConfig()
    layout: LayoutConfig = LayoutConfig()
    crowd: CrowdConfig = CrowdConfig()
    # also estimate every frame flipped left-right (the plausibility check's second opinion)
    mirror: bool = False


@dataclass(frozen=True)
class RangeResult:
    """What a range gave: per decoded frame its index, the people found and a thumbnail."""

    job: RangeJob
    frames: np.ndarray  # (n,) int64, 25 fps frame indices (frames past the video's end absent)
    detections: list[Detections]
    thumbnails: np.ndarray  # (n, h, w) uint8 grey
    cpu_s: float  # CPU time the job took in its process (all threads: decode + inference)
    pid: int  # the process that ran it
    error: str | None = None  # why the range could not be decoded (then nothing was found)
    cuts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # shots start here
    # Pieces of the range (between cuts) shown as a split screen and estimated per panel:
    # (first frame, stop frame, seam as a fraction of the width)
    split: tuple[tuple[int, int, float], ...] = ()
    # Pieces with a picture-in-picture inset, estimated as the inset and the frame around it:
    # (first frame, stop frame, (x0, y0, x1, y1) of the inset as fractions)
    insets: tuple[tuple[int, int, tuple[float, float, float, float]], ...] = ()
    # The people counted in the range's counted frames (tasks/pose/crowd.py): (frame, (P,)
    # torso sizes in frame widths), whatever the layout
    crowd: tuple[tuple[int, np.ndarray], ...] = ()
    # With RangeJob.mirror: per frame, the people found in the frame flipped left-right, mapped
    # back to the frame (Detections.mirrored), from the full frame whatever the layout
    mirrored: list[Detections] = field(default_factory=list)
    # EstimatorConfig.redetect: frames re-detected, and of those, frames where someone lost
    # by the tracking landmarker was added
    redetect_tried: int = 0
    redetected: int = 0

    @classmethod
    def unreadable(cls, job: RangeJob, error: VideoDecodeError) -> RangeResult:
        """A range whose frames could not be decoded: no frames, the error kept for the verdict."""
        return cls(job, np.zeros(0, np.int64), [], np.zeros((0, 1, THUMBNAIL_WIDTH), np.uint8),
                   0.0, os.getpid(), str(error))


def prefetch(items: Iterable[T], depth: int = PREFETCH_FRAMES) -> Iterator[T]:
    """Iterate `items` in a background thread, `depth` ahead (PyAV decodes without the GIL)."""
    buffer: queue.Queue[tuple[str, object]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        buffer.put(("item", item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            buffer.put(("end", None))
        except BaseException as exc:  # handed to the consumer, re-raised there
            buffer.put(("error", exc))

    worker = threading.Thread(target=produce, name="pose-decode", daemon=True)
    worker.start()
    try:
        while True:
            kind, value = buffer.get()
            if kind == "end":
                return
            if kind == "error":
                assert isinstance(value, BaseException)
                raise value
            yield value  # type: ignore[misc]
    finally:
        stop.set()
        worker.join()


def thumbnail(rgb: np.ndarray) -> np.ndarray:
    import cv2

    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    height = max(1, round(grey.shape[0] * THUMBNAIL_WIDTH / grey.shape[1]))
    return cv2.resize(grey, (THUMBNAIL_WIDTH, height), interpolation=cv2.INTER_AREA)


def colour_thumbnail(rgb: np.ndarray) -> np.ndarray:
    """The small RGB frame the cut detector looks at."""
    import cv2

    height = max(1, round(rgb.shape[0] * SHOT_THUMBNAIL_WIDTH / rgb.shape[1]))
    return cv2.resize(rgb, (SHOT_THUMBNAIL_WIDTH, height), interpolation=cv2.INTER_AREA)


def timestamp_ms(frame: int) -> int:
    """The VIDEO-mode timestamp of 25 fps frame `frame` (strictly increasing in the frame)."""
    return round(frame * 1000 / FPS)


def _pieces(frames: np.ndarray, cuts: np.ndarray) -> list[tuple[int, int]]:
    """Positions [a, b) of a range's pieces between its cuts."""
    starts = np.searchsorted(frames, np.asarray(cuts, np.int64))
    bounds = sorted({0, len(frames), *[int(s) for s in starts if 0 < s < len(frames)]})
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def split_pieces(frames: np.ndarray, cuts: np.ndarray, thumbnails: np.ndarray,
                 config: LayoutConfig) -> list[tuple[int, int, float]]:
    """The pieces of a range (between its cuts) that show a split screen: (first, stop, seam).

    frames: (n,) the range's decoded 25 fps indices; thumbnails: (n, h, w) their grey
    thumbnails; cuts: frames where a shot starts.
    """
    if not config.detect or len(frames) == 0:
        return []
    found = []
    for a, b in _pieces(frames, cuts):
        seam = shot_seam(thumbnails[a:b], config)
        if seam is not None:
            found.append((int(frames[a]), int(frames[b - 1]) + 1, seam))
    return found


def inset_pieces(frames: np.ndarray, cuts: np.ndarray, thumbnails: np.ndarray,
                 config: LayoutConfig, split: list[tuple[int, int, float]]
                 ) -> list[tuple[int, int, tuple[float, float, float, float]]]:
    """The pieces (not split screens) with a picture-in-picture inset: (first, stop, box)."""
    if not config.detect or len(frames) == 0:
        return []
    taken = {first for first, _, _ in split}
    found = []
    for a, b in _pieces(frames, cuts):
        if int(frames[a]) in taken:
            continue
        box = shot_inset(thumbnails[a:b], config)
        if box is not None:
            found.append((int(frames[a]), int(frames[b - 1]) + 1, box))
    return found


def _estimator_opener(job: RangeJob, open_estimator: Callable[[], PoseEstimator] | None
                      ) -> Callable[[], PoseEstimator]:
    """What opens one more estimator for a panel: the caller's, or the job's MediaPipe one."""
    if open_estimator is not None:
        return open_estimator
    return lambda: MediaPipePoseEstimator(job.estimator, job.model_path)


def _decoded(job: RangeJob, first: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
    """Frames [first, stop) of the job's video at the estimator's inference width."""
    return sample_frames(job.media_path, FrameRange(first, stop),
                         max_width=job.estimator.inference_width)


def estimate_panels(job: RangeJob, first: int, stop: int, seam: float,
                    open_estimator: Callable[[], PoseEstimator] | None = None,
                    ) -> dict[int, Detections]:
    """Frames [first, stop) of a split screen, each panel through a landmarker of its own;
    per frame, the people of both panels in full-frame coordinates (`Detections.panel` set).

    open_estimator: a fresh estimator per panel (default: the job's MediaPipe landmarker).
    """
    fresh = _estimator_opener(job, open_estimator)
    found: dict[int, Detections] = {}
    decoded = _decoded(job, first, stop)
    with fresh() as left, fresh() as right:
        for frame, rgb in prefetch(decoded):
            width = rgb.shape[1]
            parts = []
            for estimator, code, (x0, x1) in zip((left, right), (LEFT, RIGHT),
                                                 panel_bounds(width, seam), strict=True):
                panel = np.ascontiguousarray(rgb[:, x0:x1])
                parts.append(estimator.estimate(panel, timestamp_ms(frame))
                             .in_frame(x0, x1, width, code))
            found[frame] = Detections.joined(parts)
    return found


def panels_from_full_frame(found: list[Detections], seam: float, enough: float
                           ) -> list[Detections] | None:
    """A split screen's full-frame detections tagged with their panel (the side of the seam the
    torso is on), when a person was found on each side in at least `enough` of the frames;
    None: the panels must be estimated on their own."""
    from tasks.pose.person_tracks import torso_centres

    tagged, both = [], 0
    for people in found:
        left = torso_centres(people, 1.0)[:, 0] < seam
        both += bool(left.any() and (~left).any())
        tagged.append(Detections(people.landmarks, people.world, people.visibility,
                                 np.where(left, LEFT, RIGHT).astype(np.int8)))
    return tagged if found and both >= enough * len(found) else None


def estimate_inset(job: RangeJob, first: int, stop: int, box: tuple[float, float, float, float],
                   open_estimator: Callable[[], PoseEstimator] | None = None,
                   ) -> dict[int, Detections]:
    """Frames [first, stop) with a picture-in-picture inset: the inset through a landmarker of
    its own, the frame around it (the inset painted over in the frame's mean colour) through
    another; per frame, both pictures' people in full-frame coordinates."""
    fresh = _estimator_opener(job, open_estimator)
    found: dict[int, Detections] = {}
    decoded = _decoded(job, first, stop)
    with fresh() as around, fresh() as inset:
        for frame, rgb in prefetch(decoded):
            height, width = rgb.shape[:2]
            x0, x1 = (min(max(int(round(f * width)), 0), width) for f in (box[0], box[2]))
            y0, y1 = (min(max(int(round(f * height)), 0), height) for f in (box[1], box[3]))
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            rest = rgb.copy()
            rest[y0:y1, x0:x1] = rgb.reshape(-1, 3).mean(axis=0).astype(np.uint8)
            parts = [around.estimate(rest, timestamp_ms(frame)).in_frame(0, width, width, FULL),
                     inset.estimate(np.ascontiguousarray(rgb[y0:y1, x0:x1]), timestamp_ms(frame))
                     .in_frame(x0, x1, width, INSET, rows=(y0, y1, height))]
            found[frame] = Detections.joined(parts)
    return found


def estimate_range(job: RangeJob) -> RangeResult:
    """Decode the job's frames (in a thread), find the people in each and the camera cuts.

    With cut detection on, one frame before the range is decoded too (not estimated), so a cut
    at the range's first frame is found even where a clip was split into ranges. Pieces between
    cuts that show a split screen (tasks/pose/layout.py) are decoded again and estimated per
    panel; their full-frame detections are replaced.
    """
    cpu_start = time.process_time()
    indices: list[int] = []
    detections: list[Detections] = []
    thumbnails: list[np.ndarray] = []
    detect_cuts = job.shots.detect_cuts
    lead_in = 1 if detect_cuts and job.frames.first > 0 else 0
    cuts = CutDetector(job.shots) if detect_cuts else None
    counted: list[tuple[int, np.ndarray]] = []
    mirrored: list[Detections] = []
    decoded = sample_frames(job.media_path, FrameRange(job.frames.first - lead_in,
                                                       job.frames.stop),
                            max_width=job.estimator.inference_width)
    # MediaPipe/LiteRT write ~45 informational lines per landmarker to fd 2 (native_log.py).
    with filtered_native_stderr(), \
            MediaPipePoseEstimator(job.estimator, job.model_path) as estimator, \
            _counter(job) as counter, _mirror(job) as mirror, \
            _redetector(job) as redetector:
        redetect = Redetection(redetector, job.estimator)
        for frame, rgb in prefetch(decoded):
            if cuts is not None:
                cuts.add(frame, colour_thumbnail(rgb))
            if frame < job.frames.first:
                continue
            indices.append(frame)
            detections.append(redetect(frame, rgb, estimator.estimate(rgb, timestamp_ms(frame))))
            if mirror is not None:
                mirrored.append(mirror.estimate(np.ascontiguousarray(rgb[:, ::-1]),
                                                timestamp_ms(frame)).mirrored())
            thumbnails.append(thumbnail(rgb))
            if counter is not None and job.crowd.counted(frame):
                counted.append((frame, _torso_sizes(counter.estimate(rgb, timestamp_ms(frame)),
                                                    rgb.shape[0] / rgb.shape[1])))
    stacked = np.stack(thumbnails) if thumbnails else np.zeros((0, 1, THUMBNAIL_WIDTH), np.uint8)
    found = np.asarray(cuts.finish() if cuts is not None else [], dtype=np.int64)
    found = found[(found >= job.frames.first) & (found < job.frames.stop)]
    frames = np.asarray(indices, dtype=np.int64)
    split = split_pieces(frames, found, stacked, job.layout)
    insets = inset_pieces(frames, found, stacked, job.layout, split)
    if split or insets:
        position = {f: i for i, f in enumerate(indices)}
        redone: list[dict[int, Detections]] = []
        split_again = []
        for first, stop, seam in split:
            mine = [position[f] for f in range(first, stop) if f in position]
            kept = panels_from_full_frame([detections[i] for i in mine], seam,
                                          job.layout.full_frame_enough)
            if kept is None:
                split_again.append((first, stop, seam))
            else:
                redone.append({int(frames[i]): d for i, d in zip(mine, kept, strict=True)})
        with filtered_native_stderr():
            redone += [estimate_panels(job, first, stop, seam)
                       for first, stop, seam in split_again]
            redone += [estimate_inset(job, first, stop, box) for first, stop, box in insets]
            for piece in redone:
                for frame, people in piece.items():
                    if frame in position:
                        detections[position[frame]] = people
    return RangeResult(job, frames, detections, stacked, time.process_time() - cpu_start,
                       os.getpid(), cuts=found, split=tuple(split), insets=tuple(insets),
                       crowd=tuple(counted), mirrored=mirrored,
                       redetect_tried=redetect.tried, redetected=redetect.redetected)


class Redetection:
    """Adds the people a tracking landmarker lost, found again by an IMAGE-mode landmarker
    (EstimatorConfig.redetect); `redetected` counts the frames where it added someone."""

    def __init__(self, landmarker: PoseEstimator | None, config: EstimatorConfig) -> None:
        self.landmarker, self.config = landmarker, config
        self.paused_until = -1
        self.tried = self.redetected = 0

    def __call__(self, frame: int, rgb: np.ndarray, tracked: Detections) -> Detections:
        if self.landmarker is None or tracked.count >= self.config.num_poses \
                or frame < self.paused_until:
            return tracked
        self.tried += 1
        found = add_missing(tracked, self.landmarker.estimate(rgb, timestamp_ms(frame)),
                            rgb.shape[0] / rgb.shape[1], self.config.duplicate_distance,
                            self.config.num_poses)
        if found.count > tracked.count:
            self.redetected += 1
        else:
            self.paused_until = frame + 1 + self.config.redetect_pause
        return found


def _redetector(job: RangeJob) -> contextlib.AbstractContextManager[PoseEstimator | None]:
    """The IMAGE-mode landmarker that finds lost people again, or nothing."""
    if not job.estimator.redetect:
        return contextlib.nullcontext()
    return MediaPipePoseEstimator(job.estimator, job.model_path, video=False)


def _mirror(job: RangeJob) -> contextlib.AbstractContextManager[PoseEstimator | None]:
    """The landmarker of the mirrored frames (VIDEO mode, tracking of its own), or nothing."""
    if not job.mirror:
        return contextlib.nullcontext()
    return MediaPipePoseEstimator(job.estimator, job.model_path)


def _counter(job: RangeJob) -> contextlib.AbstractContextManager[PoseEstimator | None]:
    """The job's people-counting landmarker (IMAGE mode, tasks/pose/crowd.py), or nothing."""
    if not job.crowd.enabled:
        return contextlib.nullcontext()
    return MediaPipePoseEstimator(job.crowd.estimator(job.estimator), job.model_path,
                                  video=False)


def _torso_sizes(found: Detections, aspect: float) -> np.ndarray:
    from tasks.pose.person_tracks import torso_sizes

    return torso_sizes(found, aspect).astype(np.float32)


def worker_context() -> BaseContext:
    """Processes forked from a server that has this module and MediaPipe imported, nothing run.

    Not plain fork: the caller may run threads (Prefect, PyAV, a landmarker) that do not survive
    a fork. Not spawn: every worker would import numpy, polars and MediaPipe again.
    """
    context = get_context("forkserver")
    context.set_forkserver_preload([__name__, "av", "cv2", "mediapipe.tasks.python.vision"])
    return context


# Worker pools live as long as this process, one per size. A fresh pool per video costs ~4 s
# before the first frame (multiprocessing re-imports the caller's __main__ module, e.g. a flow
# with Prefect, in every new worker): more than a short clip's inference. Concurrent stage
# calls (Prefect runs videos in threads) share the pool, so the cores are never oversubscribed.
_POOLS: dict[int, ProcessPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """The process-wide pool of `workers` pose workers (created on first use)."""
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = owned_pool(workers, worker_context())
            _POOLS[workers] = pool
        return pool


def _discard_pool(workers: int, pool: ProcessPoolExecutor) -> None:
    with _POOLS_LOCK:
        if _POOLS.get(workers) is pool:
            del _POOLS[workers]
    pool.shutdown(wait=False, cancel_futures=True)


def run_jobs(
    jobs: list[RangeJob],
    workers: int,
    on_done: Callable[[RangeResult], None] | None = None,
    estimate: Callable[[RangeJob], RangeResult] = estimate_range,
) -> list[RangeResult]:
    """Run every job (in the pool of `workers` processes when > 1); results in job order.

    estimate: what runs one job (a module-level function, so the workers can import it).
    A range that cannot be decoded (VideoDecodeError) gives `RangeResult.unreadable`: one bad
    stretch of a file costs its own clip, not the video's other clips.
    """
    if workers <= 1 or len(jobs) <= 1:
        results = []
        for job in jobs:
            try:
                results.append(estimate(job))
            except VideoDecodeError as exc:
                results.append(RangeResult.unreadable(job, exc))
            if on_done is not None:
                on_done(results[-1])
        return results
    pool = worker_pool(workers)
    done: dict[int, RangeResult] = {}
    # longest first: the last job to finish is a short one, so no core idles long
    order = sorted(range(len(jobs)), key=lambda i: -len(jobs[i].frames))
    futures = {pool.submit(estimate, jobs[i]): i for i in order}
    try:
        for future in as_completed(futures):
            try:
                done[futures[future]] = future.result()
            except VideoDecodeError as exc:
                done[futures[future]] = RangeResult.unreadable(jobs[futures[future]], exc)
            if on_done is not None:
                on_done(done[futures[future]])
    except BrokenProcessPool:
        # a worker died (killed, out of memory): the next call starts a new pool
        _discard_pool(workers, pool)
        raise
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    return [done[i] for i in range(len(jobs))]
