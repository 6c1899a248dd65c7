"""Pose stage: both people of every candidate clip in 2D and 3D, tracked, named, filtered.

Paper IV-B/IV-C. For one video: read its `videos` row (media file) and its `clips`, decode only
the candidate clips' frames at 25 fps, run the landmarker (one per worker process, decode
overlapped with inference), track the two people and name host and guest by the show's host
side, judge each clip (filters.py), and write

* `poses` (partition show/video_id): both people in every frame of every kept clip where both
  were tracked: 12 keypoints 2D (normalised image coordinates) and 3D (metres, the paper's
  frame), visibility, role, speaking (= the clip's speaker), track id, swap flag;
* `clip_poses` (same partition): the verdict on every candidate clip (kept / drop_reason /
  n_frames / two_person_fraction). Candidates are the clips the speaker stage kept; `clips`
  itself is never rewritten (one writer per table), the view `clip_status` joins the two;
* `video_poses` (same partition): the verdict on the video itself, so a video that gives no
  training data says why (unreadable, too short, no speech, no candidate clip).
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
from prefect import get_run_logger, task
from prefect.context import TaskRunContext

from storage_schemas import get_table, io, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, N_KEYPOINTS
from storage_schemas.poses import PANELS
from storage_schemas.video_poses import JUDGED, NO_CANDIDATE, NO_SPEECH
from storage_schemas.video_poses import TOO_SHORT as VIDEO_TOO_SHORT
from storage_schemas.video_poses import UNREADABLE as VIDEO_UNREADABLE
from tasks.core.caching import stage_cache
from tasks.core.pool_size import AUTOMATIC, pool_size
from tasks.core.progress import Progress
from tasks.gesture.keypoints import (
    N_LANDMARKS,
    landmark_index,
    landmarks_to_keypoints,
    mediapipe_world_to_paper,
)
from tasks.pose.batch import RangeJob, RangeResult, estimate_range, run_jobs
from tasks.pose.bundle import ensure_pose_bundle
from tasks.pose.crowd import CrowdConfig, crowded_fraction
from tasks.pose.decode import FrameRange, VideoDecodeError, VideoProbe, probe_video
from tasks.pose.estimator import Detections, EstimatorConfig
from tasks.pose.filters import (
    CLOSE_UP_ONE,
    TOO_SHORT,
    UNREADABLE,
    ClipFilterConfig,
    ClipVerdict,
    judge_clip,
)
from tasks.pose.layout import (
    CLOSE_UP,
    PICTURE_IN_PICTURE,
    SPLIT_SCREEN,
    TWO_SHOT,
    LayoutConfig,
    is_close_up,
)
from tasks.pose.person_tracks import (
    HOST_SIDES,
    MISSING,
    HostSide,
    RoleTracks,
    TrackingConfig,
    assign_roles_by_shot,
    torso_centres,
    torso_sizes,
)
from tasks.pose.plausibility import PlausibilityConfig, implausible_frames
from tasks.pose.shots import ShotConfig, shot_index, shot_runs

POSES = get_table("poses")
CLIP_POSES = get_table("clip_poses")
VIDEO_POSES = get_table("video_poses")
SOURCE = "mediapipe"
_LEFT_SHOULDER = landmark_index("left_shoulder")
_RIGHT_SHOULDER = landmark_index("right_shoulder")


@dataclass(frozen=True)
class PoseStageConfig:
    """Everything the pose stage's output depends on, plus how many processes to use."""

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    filters: ClipFilterConfig = field(default_factory=ClipFilterConfig)
    shots: ShotConfig = field(default_factory=ShotConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    # One landmarker per worker process (the landmarker keeps about one core busy); 0: this
    # host's cores (at most 8) shared by the Dask workers on it (tasks/core/pool_size.py).
    workers: int = AUTOMATIC
    # Clips longer than this are cut into pieces for the workers (a fresh landmarker each).
    chunk_s: float = 20.0

    def __post_init__(self) -> None:
        if self.workers < 0:
            raise ConfigError(f"workers must be >= 1, or 0 for this host's share of its cores, "
                              f"got {self.workers}")
        if self.chunk_s < 1.0:
            raise ConfigError(f"chunk_s must be >= 1 s, got {self.chunk_s}")


@dataclass(frozen=True)
class PoseStageResult:
    """What the stage wrote for one video."""

    show: str
    video_id: str
    verdict: str  # the video's verdict (storage_schemas.video_poses.VIDEO_VERDICTS)
    detail: str | None  # why, in words, when no clip was judged or some were unreadable
    poses: io.WriteResult  # 0 rows when no clip was kept
    clip_poses: io.WriteResult
    video_poses: io.WriteResult
    clips_judged: int
    clips_kept: int
    drop_reasons: dict[str, int]
    frames_decoded: int
    frames_written: int  # frames with both people in kept clips (rows = 2 x this)
    swaps_repaired: int
    seconds: float  # wall clock of the whole stage for this video
    cpu_s: float  # CPU time: this process plus the workers' jobs (load-independent cost)
    # frames where the tracking landmarker had lost someone and a re-detection found them
    # (EstimatorConfig.redetect), and frames re-detected in all
    frames_redetected: int = 0
    frames_redetect_tried: int = 0


@dataclass(frozen=True)
class ClipPoses:
    """One judged clip: the verdict and, when kept, its `poses` rows."""

    clip_id: str
    verdict: ClipVerdict
    n_frames: int
    rows: pa.Table | None
    n_shots: int = 0  # camera shots of the clip long enough to use
    short_shot_frames: int = 0  # frames in shots too short to use (not judged, not written)
    layout: str | None = None  # the usable shots' layouts, '+'-joined (tasks/pose/layout.py)
    closeup_frames: int = 0  # frames of close-up shots of one person (not judged, not written)


def is_candidate(clips: pl.DataFrame) -> pl.Series:
    """Clips this stage judges: those the speaker stage kept."""
    return clips.get_column("kept")


def video_media(settings: Settings, show: str, video_id: str) -> tuple[str, str]:
    """(local media path, sha256) of an ingested video; InputError naming what is missing."""
    videos = io.read("videos", settings, show=show, video_id=video_id)
    if videos.height == 0:
        raise InputError(f"video {show}/{video_id} is not in the videos table: ingest it first")
    row = videos.row(0, named=True)
    if row["status"] != "ok" or row["media_path"] is None:
        raise InputError(
            f"video {show}/{video_id} has status {row['status']!r} ({row['error']}): "
            "there is no media to estimate poses on; fix the download and rerun ingest"
        )
    path = Path(layout.resolve_stored(settings, row["media_path"]) or "")
    if not path.is_file():
        raise InputError(f"media file {path} of video {show}/{video_id} does not exist: "
                         "rerun the download")
    return str(path), row["sha256"]


def read_clips(settings: Settings, show: str, video_id: str) -> pl.DataFrame:
    clips = io.read("clips", settings, show=show, video_id=video_id).sort("clip_index")
    if clips.height == 0:
        raise InputError(f"video {show}/{video_id} has no clips: run segment_speakers first")
    return clips


def _stack(results: list[RangeResult]) -> tuple[np.ndarray, list[Detections], np.ndarray]:
    frames = np.concatenate([r.frames for r in results]) if results else np.zeros(0, np.int64)
    detections = [d for r in results for d in r.detections]
    thumbnails = [r.thumbnails for r in results if len(r.frames)]
    return frames, detections, (np.concatenate(thumbnails) if thumbnails
                                else np.zeros((0, 1, 1), np.uint8))


def _panels(detections: list[Detections], chosen: np.ndarray, which: np.ndarray) -> list[str]:
    """The panel (storage_schemas.poses.PANELS) one role was found in, in frames `which`."""
    return [PANELS[int(detections[t].panels[int(chosen[t])])] for t in np.flatnonzero(which)]


def _person(detections: list[Detections], chosen: np.ndarray, which: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Landmarks (F, 33, 2), world (F, 33, 3), visibility (F, 33) of one role in frames `which`."""
    picks = [(detections[t], int(chosen[t])) for t in np.flatnonzero(which)]
    return (np.stack([d.landmarks[i] for d, i in picks]),
            np.stack([d.world[i] for d, i in picks]),
            np.stack([d.visibility[i] for d, i in picks]))


def mirrored_keypoints(person: Detections, mirrored: list[Detections], aspect: float
                       ) -> np.ndarray:
    """(F, 12, 2) one person's 2D keypoints as the mirrored pass saw them: in each frame the
    mirrored detection whose torso centre is nearest the person's, within half their shoulder
    width (NaN where none is). person: their own detections in the F frames, stacked (one per
    frame); mirrored: the mirrored pass's people in those frames."""
    out = np.full((person.count, N_KEYPOINTS, 2), np.nan, np.float32)
    centres = torso_centres(person, aspect)
    widths = shoulder_widths(person, aspect)
    for t, found in enumerate(mirrored):
        if found.count == 0:
            continue
        distance = np.linalg.norm(torso_centres(found, aspect) - centres[t], axis=-1)
        nearest = int(np.argmin(distance))
        if distance[nearest] <= 0.5 * widths[t]:
            out[t] = landmarks_to_keypoints(found.landmarks[nearest:nearest + 1],
                                            found.visibility[nearest:nearest + 1])[0][0]
    return out


def _fixed_lists(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, width)


def pose_rows(clip: dict[str, Any], frames: np.ndarray, detections: list[Detections],
              roles: RoleTracks, shot: np.ndarray | None = None,
              plausibility: PlausibilityConfig | None = None, aspect: float = 9 / 16,
              mirrored: list[Detections] | None = None) -> pa.Table:
    """The `poses` rows of one clip: host block then guest block, frames increasing.

    shot: (T,) the camera shot of each frame within the clip (tasks.pose.shots); None = one.
    aspect: the frame's height / width (the plausibility check's 2D distances).
    mirrored: (T,) per frame the people of the mirrored pass (RangeResult.mirrored), or None.
    """
    which = roles.both
    frame_idx = frames[which].astype(np.int32)
    shots = np.zeros(len(frames), np.int32) if shot is None else shot
    blocks = []
    for role, chosen, track in (("host", roles.host, roles.track_of("host")),
                                ("guest", roles.guest, roles.track_of("guest"))):
        landmarks, world, visibility = _person(detections, chosen, which)
        kp_2d, vis = landmarks_to_keypoints(landmarks, visibility)  # (F, 12, 2), (F, 12)
        kp_world, _ = landmarks_to_keypoints(world, visibility)  # (F, 12, 3)
        kp_3d = mediapipe_world_to_paper(kp_world)
        n = len(frame_idx)
        mirror_2d = None if mirrored is None else mirrored_keypoints(
            Detections(landmarks, world, visibility),
            [mirrored[t] for t in np.flatnonzero(which)], aspect)
        implausible = np.zeros(n, dtype=bool)
        for a, b in shot_runs(shots[which]):  # per shot: one camera's view of the person
            implausible[a:b] = implausible_frames(
                kp_3d[a:b], frame_idx[a:b], plausibility or PlausibilityConfig(), kp_2d[a:b],
                aspect, None if mirror_2d is None else mirror_2d[a:b])
        blocks.append(pa.table({
            "clip_id": pa.array([clip["clip_id"]] * n, pa.string()),
            "frame": pa.array(frame_idx, pa.int32()),
            "time_s": pa.array(frame_idx / FPS, pa.float64()),
            "role": pa.array([role] * n, pa.string()),
            "track_id": pa.array(track[which].astype(np.int32)),
            "shot": pa.array(shots[which].astype(np.int32)),
            "panel": pa.array(_panels(detections, chosen, which), pa.string()),
            "speaking": pa.array(np.full(n, clip["speaker"] == role)),
            "keypoints_2d": _fixed_lists(kp_2d, 2 * N_KEYPOINTS),
            "keypoints_3d": _fixed_lists(kp_3d, 3 * N_KEYPOINTS),
            "visibility": _fixed_lists(np.clip(vis, 0.0, 1.0), N_KEYPOINTS),
            "swap_repaired": pa.array(roles.swap_repaired[which]),
            "implausible": pa.array(implausible),
            "source": pa.array([SOURCE] * n, pa.string()),
        }))
    return pa.concat_tables(blocks)


def main_torso(detections: list[Detections], roles: RoleTracks, aspect: float) -> float:
    """The host's and guest's median torso size (frame widths); 0 when neither was found."""
    sizes = [torso_sizes(d, aspect) for d in detections]
    main = [sizes[t][i] for t in range(len(detections))
            for i in (roles.host[t], roles.guest[t]) if i != MISSING]
    return float(np.median(main)) if main else 0.0


def third_person_frames(detections: list[Detections], roles: RoleTracks, aspect: float,
                        ratio: float, used: np.ndarray) -> np.ndarray:
    """(T,) bool: frames (of the `used` ones) with three or more people as big as the two,
    among the tracking pass's detections (it sees a third only with num_poses >= 3).

    "As big": a torso at least `ratio` x the host's and guest's median torso, so a small figure
    in the background (audience, passers-by) is no third person. Counting people per frame, not
    identities, keeps a tracker's lost-and-found person from looking like a third one.
    """
    crowded = np.zeros(len(detections), dtype=bool)
    reference = main_torso(detections, roles, aspect)
    if reference <= 0:
        return crowded
    for t in np.flatnonzero(used):
        crowded[t] = int((torso_sizes(detections[t], aspect) >= ratio * reference).sum()) >= 3
    return crowded


def third_person_fraction(results: list[RangeResult], frames: np.ndarray,
                          detections: list[Detections], roles: RoleTracks, aspect: float,
                          ratio: float, used: np.ndarray, expected: int) -> float:
    """The share of the clip's usable frames with a third person as big as the two: the larger
    of the tracking pass's (of `expected` frames) and the counting pass's (of its counted
    frames, tasks/pose/crowd.py)."""
    tracked = third_person_frames(detections, roles, aspect, ratio, used)
    fraction = int(tracked.sum()) / expected if expected else 0.0
    counted = [c for r in results for c in r.crowd]
    if counted:
        usable = set(frames[used].tolist())
        fraction = max(fraction, crowded_fraction(counted, usable,
                                                  main_torso(detections, roles, aspect), ratio))
    return fraction


def shoulder_widths(found: Detections, aspect: float) -> np.ndarray:
    """(P,) left-to-right shoulder distance of each person, in frame widths."""
    scale = np.array([1.0, aspect], np.float32)
    return np.linalg.norm((found.landmarks[:, _LEFT_SHOULDER] - found.landmarks[:, _RIGHT_SHOULDER])
                          * scale, axis=-1)


def shot_layouts(runs: list[tuple[int, int]], frames: np.ndarray, detections: list[Detections],
                 split: list[tuple[int, int, Any]], aspect: float, config: LayoutConfig,
                 insets: list[tuple[int, int, Any]] = ()) -> list[str]:
    """The layout of each shot (tasks/pose/layout.py): split screen / picture-in-picture where
    the estimator ran per panel / on the inset on most of its frames, close-up of one person,
    else two-shot."""
    def covered(pieces: list[tuple[int, int, Any]]) -> np.ndarray:
        inside = np.zeros(len(frames), bool)
        for first, stop, _ in pieces:
            inside |= (frames >= first) & (frames < stop)
        return inside

    in_split, in_inset = covered(split), covered(list(insets))
    layouts = []
    for a, b in runs:
        if b > a and in_split[a:b].mean() > 0.5:
            layouts.append(SPLIT_SCREEN)
        elif b > a and in_inset[a:b].mean() > 0.5:
            layouts.append(PICTURE_IN_PICTURE)
        elif config.detect and is_close_up(
                [shoulder_widths(d, aspect) for d in detections[a:b]], config):
            layouts.append(CLOSE_UP)
        else:
            layouts.append(TWO_SHOT)
    return layouts


def judge_and_rows(clip: dict[str, Any], results: list[RangeResult],
                   frame_size: tuple[int, int], host_side: HostSide,
                   config: PoseStageConfig) -> tuple[ClipPoses, RoleTracks]:
    """Cut at camera cuts, lay out, track, name and judge one clip from its estimator results.

    Each shot is tracked on its own (no identity crosses a cut). Shots shorter than
    `config.shots.min_shot_frames` and close-ups of one person (tasks/pose/layout.py) are left
    out: their frames are neither judged nor written, and are counted in `short_shot_frames` /
    `closeup_frames`; a clip left with too few frames by close-ups is "close-up of one person".
    Pure: no I/O.
    """
    frames, detections, thumbnails = _stack(results)
    width, height = frame_size
    aspect = height / width
    cuts = np.concatenate([r.cuts for r in results]) if results else np.zeros(0, np.int64)
    shot = shot_index(frames, cuts)
    runs = shot_runs(shot)
    short = frozenset(i for i, (a, b) in enumerate(runs)
                      if b - a < config.shots.min_shot_frames)
    short_frames = sum(runs[i][1] - runs[i][0] for i in short)
    split = [piece for r in results for piece in r.split]
    insets = [piece for r in results for piece in r.insets]
    layouts = shot_layouts(runs, frames, detections, split, aspect, config.layout, insets)
    closeups = frozenset(i for i in range(len(runs))
                         if i not in short and layouts[i] == CLOSE_UP)
    closeup_frames = sum(runs[i][1] - runs[i][0] for i in closeups)
    left_out = short | closeups
    roles = assign_roles_by_shot(detections, runs, aspect, host_side, config.tracking,
                                 skip=left_out)
    both = roles.both
    pair_landmarks = np.zeros((0, 2, N_LANDMARKS, 2), np.float32)  # (F, host|guest, 33, 2)
    pair_visibility = np.zeros((0, 2, N_LANDMARKS), np.float32)
    if both.any():
        host_lm, _, host_vis = _person(detections, roles.host, both)
        guest_lm, _, guest_vis = _person(detections, roles.guest, both)
        pair_landmarks = np.stack([host_lm, guest_lm], axis=1)
        pair_visibility = np.stack([host_vis, guest_vis], axis=1)
    # the clip's frames, decoded or not (frames missing from the file count against the clip),
    # less those of shots left out (too short, close-ups)
    expected = sum(len(r.job.frames) for r in results) - short_frames - closeup_frames
    used = [i for i in range(len(runs)) if i not in left_out]
    usable_frames = np.zeros(len(frames), bool)  # frames of the shots long enough to use
    for i in used:
        usable_frames[runs[i][0]:runs[i][1]] = True
    named = list(dict.fromkeys(layouts[i] for i in range(len(runs)) if i not in short))
    layout = "+".join(named) if named else None
    if closeup_frames and expected < config.filters.min_frames:
        verdict = ClipVerdict(False, CLOSE_UP_ONE, 0.0, {"closeup_frames": float(closeup_frames)})
    else:
        third = third_person_fraction(results, frames, detections, roles, aspect,
                                      config.tracking.background_size_ratio, usable_frames,
                                      expected)
        verdict = judge_clip(expected, pair_landmarks, pair_visibility, thumbnails[usable_frames]
                             if len(thumbnails) == len(frames) else thumbnails, frame_size,
                             config.filters, third)
    mirrored = [d for r in results for d in r.mirrored]
    rows = pose_rows(clip, frames, detections, roles, shot, config.plausibility, aspect,
                     mirrored if mirrored and len(mirrored) == len(frames) else None) \
        if verdict.kept else None
    return ClipPoses(clip["clip_id"], verdict, int(both.sum()) if verdict.kept else 0, rows,
                     n_shots=len(used), short_shot_frames=short_frames, layout=layout,
                     closeup_frames=closeup_frames), roles


def estimate_video_poses(
    show: str,
    video_id: str,
    settings: Settings,
    config: PoseStageConfig = PoseStageConfig(),
    host_side: HostSide = "left",
    estimate: Callable[[RangeJob], RangeResult] = estimate_range,
    progress: bool = False,
    raise_unreadable: bool = False,
) -> PoseStageResult:
    """Run the pose stage for one video and write its tables (see module docstring).

    Every video gets a verdict in `video_poses`, also one with nothing to judge (no speech, no
    kept turn, too short, unreadable), and every candidate clip one in `clip_poses`.
    estimate: the per-range estimator (MediaPipe by default; unit tests pass a fake).
    raise_unreadable: raise VideoDecodeError instead of recording "unreadable" (the Prefect
    task does so on all but its last attempt, since decoding can fail transiently).
    """
    if host_side not in HOST_SIDES:
        raise ConfigError(f"host_side must be one of {list(HOST_SIDES)}, got {host_side!r}")
    started, cpu_started = time.perf_counter(), time.process_time()
    media_path, _ = video_media(settings, show, video_id)
    clips = io.read("clips", settings, show=show, video_id=video_id).sort("clip_index")
    candidates = clips.filter(is_candidate(clips)).to_dicts() if clips.height else []
    try:
        probe: VideoProbe | None = probe_video(media_path)
        unreadable = None
    except VideoDecodeError as exc:
        if raise_unreadable:
            raise
        probe, unreadable = None, str(exc)

    judged: list[ClipPoses] = []
    results: list[RangeResult] = []
    swaps = 0
    short = probe is not None and probe.n_frames is not None \
        and probe.n_frames < config.filters.min_frames
    if probe is None or short:
        reason = UNREADABLE if probe is None else TOO_SHORT
        judged = [ClipPoses(c["clip_id"], ClipVerdict(False, reason, 0.0, {}), 0, None)
                  for c in candidates]
    elif candidates:
        chunk = max(1, round(config.chunk_s * FPS))
        model_path = str(ensure_pose_bundle(settings, config.estimator.model_path))
        jobs: list[RangeJob] = []
        owner: list[int] = []  # clip (position in candidates) of each job
        for position, clip in enumerate(candidates):
            for piece in FrameRange.of_span(clip["start_s"], clip["end_s"]).split(chunk):
                jobs.append(RangeJob(media_path, piece, config.estimator, model_path,
                                     config.shots, config.layout, config.crowd,
                                     mirror=config.plausibility.enabled
                                     and config.plausibility.mirror_check))
                owner.append(position)
        results = _run_with_progress(jobs, pool_size(config.workers), estimate, progress,
                                     f"poses {video_id}")
        errors = [r.error for r in results if r.error is not None]
        if errors and raise_unreadable:
            raise VideoDecodeError(errors[0])
        frame_size = (probe.width, probe.height)
        for position, clip in enumerate(candidates):
            mine = [r for r, o in zip(results, owner, strict=True) if o == position]
            if any(r.error is not None for r in mine):
                judged.append(ClipPoses(clip["clip_id"], ClipVerdict(False, UNREADABLE, 0.0, {}),
                                        0, None))
                continue
            clip_poses, roles = judge_and_rows(clip, mine, frame_size, host_side, config)
            swaps += int(roles.swap_repaired[roles.both].sum()) if clip_poses.rows is not None \
                else 0
            judged.append(clip_poses)
        unreadable = errors[0] if errors else None

    verdict = video_verdict(clips, judged, probe, unreadable, config.filters.min_frames)
    tables = [c.rows for c in judged if c.rows is not None]
    poses_written, verdicts_written, video_written = write_pose_outputs(
        show, video_id, pa.concat_tables(tables) if tables else [], verdict_rows(judged),
        settings, verdict)
    reasons = Counter(c.verdict.drop_reason for c in judged if not c.verdict.kept)
    return PoseStageResult(
        show=show, video_id=video_id, verdict=verdict["verdict"], detail=verdict["detail"],
        poses=poses_written, clip_poses=verdicts_written, video_poses=video_written,
        clips_judged=len(judged), clips_kept=sum(c.verdict.kept for c in judged),
        drop_reasons=dict(sorted(reasons.items())),
        frames_decoded=sum(len(r.frames) for r in results),
        frames_written=sum(c.n_frames for c in judged), swaps_repaired=swaps,
        seconds=time.perf_counter() - started,
        cpu_s=time.process_time() - cpu_started
        + sum(r.cpu_s for r in results if r.pid != os.getpid()),
        frames_redetected=sum(r.redetected for r in results),
        frames_redetect_tried=sum(r.redetect_tried for r in results),
    )


def video_verdict(clips: pl.DataFrame, judged: list[ClipPoses], probe: VideoProbe | None,
                  unreadable: str | None, min_frames: int) -> dict[str, Any]:
    """The `video_poses` row (partition columns out): what this stage made of the video.

    The first that applies: unreadable (the file, or every candidate clip, cannot be decoded),
    too short (fewer frames than one step of the models), no speech (the speaker stage wrote
    no turn), no candidate clip (it dropped every turn), else its clips were judged.
    """
    n_frames = 0 if probe is None else int(probe.n_frames or 0)
    kept = sum(c.verdict.kept for c in judged)
    row = {"n_frames": n_frames, "clips_judged": len(judged), "clips_kept": kept,
           "frames_written": sum(c.n_frames for c in judged)}
    bad = [c for c in judged if c.verdict.drop_reason == UNREADABLE]
    if probe is None or (judged and len(bad) == len(judged)):
        return {"verdict": VIDEO_UNREADABLE, "detail": unreadable, **row}
    if probe.n_frames is not None and probe.n_frames < min_frames:
        return {"verdict": VIDEO_TOO_SHORT, "detail": (
            f"{probe.duration_s:.2f} s long: {probe.n_frames} frame(s) at {FPS:g} fps, fewer "
            f"than one step of the models ({min_frames} frames)"), **row}
    if clips.height == 0:
        return {"verdict": NO_SPEECH, "detail": (
            "the speaker stage found no speech turn in this video (its clips partition is "
            "empty; if segment_speakers has not run on it, run it first)"), **row}
    if not judged:
        reasons = Counter(clips.get_column("drop_reason").fill_null("?").to_list())
        listed = ", ".join(f"{n} {r!r}" for r, n in sorted(reasons.items()))
        return {"verdict": NO_CANDIDATE, "detail": (
            f"the speaker stage dropped all {clips.height} clip(s): {listed}"), **row}
    detail = None
    if bad:
        detail = f"{len(bad)} of {len(judged)} clip(s) unreadable: {unreadable}"
    return {"verdict": JUDGED, "detail": detail, **row}


def verdict_rows(judged: list[ClipPoses]) -> list[dict[str, Any]]:
    """The `clip_poses` rows (partition columns out) of the judged clips."""
    return [{"clip_id": c.clip_id, "kept": c.verdict.kept, "drop_reason": c.verdict.drop_reason,
             "n_frames": c.n_frames, "two_person_fraction": c.verdict.two_person_fraction,
             "n_shots": c.n_shots, "short_shot_frames": c.short_shot_frames,
             "layout": c.layout, "closeup_frames": c.closeup_frames}
            for c in judged]


def write_pose_outputs(show: str, video_id: str, poses: pa.Table | list, verdicts: Any,
                       settings: Settings, video: dict[str, Any] | None = None
                       ) -> tuple[io.WriteResult, io.WriteResult, io.WriteResult]:
    """The one writer of `poses`, `clip_poses` and `video_poses`: one video's frames and verdicts.

    The Synth Show's ground-truth mode writes its known poses through here too. A video with
    no kept clip gets an empty `poses` partition (an earlier run's rows are removed).
    video: the `video_poses` row; None = "clips judged", counted from `verdicts` and `poses`.
    """
    if video is None:
        listed = verdicts.to_pylist() if isinstance(verdicts, pa.Table) else list(verdicts)
        frames = sum(int(v["n_frames"]) for v in listed)
        video = {"verdict": JUDGED, "detail": None, "n_frames": frames,
                 "clips_judged": len(listed), "clips_kept": sum(bool(v["kept"]) for v in listed),
                 "frames_written": frames}
    poses_written = io.write_partition(POSES, poses, settings, show=show, video_id=video_id)
    verdicts_written = io.write_partition(CLIP_POSES, verdicts, settings, show=show,
                                          video_id=video_id)
    video_written = io.write_partition(VIDEO_POSES, [video], settings, show=show,
                                       video_id=video_id)
    return poses_written, verdicts_written, video_written


def remove_pose_outputs(show: str, video_id: str, settings: Settings) -> int:
    """Remove a withdrawn video's frames and verdicts (one commit per table); rows removed."""
    return (io.delete_where(POSES, settings, show=show, video_id=video_id)
            + io.delete_where(CLIP_POSES, settings, show=show, video_id=video_id)
            + io.delete_where(VIDEO_POSES, settings, show=show, video_id=video_id))


def _run_with_progress(jobs: list[RangeJob], workers: int,
                       estimate: Callable[[RangeJob], RangeResult],
                       progress: bool, what: str) -> list[RangeResult]:
    """Run the jobs, reporting frames done in the run log and a Prefect progress artifact
    (tasks/core/progress.py); `progress` adds a terminal bar for interactive use."""
    total = sum(len(j.frames) for j in jobs)
    with Progress(what, total=total, unit="frames") as reported:
        if not progress:
            return run_jobs(jobs, workers, estimate=estimate,
                            on_done=lambda r: reported.advance(len(r.job.frames)))
        from tqdm import tqdm

        with tqdm(total=total, unit="frame", desc="poses") as bar:
            def done(result: RangeResult) -> None:
                bar.update(len(result.job.frames))
                reported.advance(len(result.job.frames))

            return run_jobs(jobs, workers, on_done=done, estimate=estimate)


# --- the Prefect task -------------------------------------------------------------------------

def media_sha256(inputs: Mapping[str, Any]) -> str | None:
    """The video's content (its `videos` row's sha256): the stage decodes its frames. None
    when the row or file is missing: the stage then records that verdict."""
    try:
        return video_media(inputs["settings"], inputs["show"], inputs["video_id"])[1]
    except InputError:
        return None


def _retry_on_decode_error(task_: Any, run: Any, state: Any) -> bool:
    # Decoding can fail transiently (a network filesystem, a file still being written);
    # configuration and schema errors will not go away on a retry.
    return isinstance(state.result(raise_on_failure=False), VideoDecodeError)


@task(name="estimate_poses", retries=2, retry_delay_seconds=[2, 10],
      retry_condition_fn=_retry_on_decode_error,
      **stage_cache(tables={"clips": ("show", "video_id")}, reads=(media_sha256,),
                    exclude=("progress",)))
def estimate_poses(
    show: str,
    video_id: str,
    settings: Settings,
    config: PoseStageConfig = PoseStageConfig(),
    host_side: HostSide = "left",
    progress: bool = False,
) -> PoseStageResult:
    """Stage: poses of both people in one video's candidate clips; clips kept or dropped.

    A video that cannot be decoded is retried (decoding can fail transiently); on the last
    attempt it is recorded as "unreadable" instead, so one bad file never fails the build.
    """
    context = TaskRunContext.get()
    last_attempt = context is None or context.task_run.run_count > context.task.retries
    result = estimate_video_poses(show, video_id, settings, config, host_side, progress=progress,
                                  raise_unreadable=not last_attempt)
    logger = get_run_logger()
    if result.detail is not None:
        logger.warning("%s/%s: %s: %s", show, video_id, result.verdict, result.detail)
    logger.info(
        "%s/%s: %s, %d/%d clips kept (dropped: %s), %d frames decoded, %d frames written, "
        "%d swaps repaired, %.1f s (%.1f frames/s, %.0f ms CPU per frame)", show, video_id,
        result.verdict, result.clips_kept, result.clips_judged, result.drop_reasons or "none",
        result.frames_decoded, result.frames_written, result.swaps_repaired, result.seconds,
        result.frames_decoded / max(result.seconds, 1e-9),
        1000 * result.cpu_s / max(result.frames_decoded, 1),
    )
    return result
