"""The fast ground-truth mode: the speaker, transcript and pose tables straight from the truth.

Rows are those the real pipeline writes for the same episode, with `source='ground_truth'`:
* clips: one per speaker turn (clip_id `<video_id>-c<NNNN>`, NNNN = the turn's index), the
  turn's speech span, confidence 1, kept (a second guest's turns dropped, as the speaker stage
  drops them, and given no poses);
* clip_poses: every clip kept, n_frames = its frames, two_person_fraction 1, its camera shots
  and layout as filmed (cameras.py; the truth holds both people also where one is off camera);
* words: every word with its espeak-ng time, assigned to its turn's clip, `approximate=False`;
* poses: both people in every frame of every clip, frames chosen as the pose stage chooses
  them (`FrameRange.of_span`: the 25 fps instants in [start_s, end_s)), track_id 0 for the host
  and 1 for the guest, `speaking` = the clip's speaker, `swap_repaired=False`, `shot` = the
  camera cuts before the frame within its clip, `panel` left / right on a split screen.
Only the pose estimator's error separates these rows from the rendered path's. Each table is
written through its owning stage's writer (`write_clips`, `write_words`, `write_pose_outputs`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from storage_schemas import get_table
from storage_schemas.core import ids
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import N_KEYPOINTS
from storage_schemas.io import WriteResult
from storage_schemas.layout import SYNTH_TRUTH_FILE, synth_dir
from tasks.audio.speakers import write_clips
from tasks.audio.speakers.stage import DROP_LATER_GUEST
from tasks.audio.transcripts import write_words
from tasks.core.caching import FileOutput
from tasks.pose.decode import FrameRange
from tasks.pose.stage import write_pose_outputs
from tasks.sources.synth_show.config import SynthShowConfig
from tasks.sources.synth_show.episode import EpisodeFiles
from tasks.sources.synth_show.ground_truth import (
    ROLES,
    TRACK_IDS,
    EpisodeTruth,
    LoadedTruth,
    generate_truths,
    read_truth,
    truth_document,
    write_truth_document,
)

SOURCE = "ground_truth"
CLIPS = get_table("clips")
WORDS = get_table("words")
POSES = get_table("poses")


def clip_id(video_id: str, clip_index: int) -> str:
    """The project's clip id scheme."""
    return ids.clip_id(video_id, clip_index)


def as_loaded(episode: EpisodeTruth | EpisodeFiles | LoadedTruth | Path) -> LoadedTruth:
    """Any form of an episode's truth -> the document + arrays form the rows are built from."""
    if isinstance(episode, LoadedTruth):
        return episode
    if isinstance(episode, EpisodeTruth):
        arrays = {name: getattr(episode, name) for name in
                  ("keypoints_2d", "keypoints_3d", "visibility")}
        return LoadedTruth(truth_document(episode), arrays)
    if isinstance(episode, EpisodeFiles):
        return read_truth(episode.folder)
    if isinstance(episode, Path | str):
        return read_truth(Path(episode))
    raise InputError(f"cannot read ground truth from {type(episode).__name__}")


def _frames(turn: dict) -> FrameRange:
    return FrameRange.of_span(float(turn["start_s"]), float(turn["end_s"]))


def _pair_turns(truth: LoadedTruth) -> list[dict]:
    """The host's and the first guest's turns: the clips the speaker stage keeps."""
    return [turn for turn in truth.document["turns"] if turn["speaker"] in ROLES]


def clip_rows(truth: LoadedTruth, show: str) -> list[dict]:
    """Every turn; a second guest's dropped as the speaker stage drops it."""
    rows = []
    for turn in truth.document["turns"]:
        kept = turn["speaker"] in ROLES
        rows.append(CLIPS.row(
            show=show, video_id=truth.video_id,
            clip_id=clip_id(truth.video_id, int(turn["index"])),
            clip_index=int(turn["index"]), start_s=float(turn["start_s"]),
            end_s=float(turn["end_s"]), speaker=turn["speaker"], confidence=1.0,
            source=SOURCE, kept=kept, drop_reason=None if kept else DROP_LATER_GUEST,
        ))
    return rows


def _views(truth: LoadedTruth) -> np.ndarray:
    """(frames,) the view of every frame (cameras.VIEW_NAMES; all two-shot in older episodes)."""
    view = truth.arrays.get("view")
    return np.zeros(int(truth.document["n_frames"]), np.int8) if view is None else view


def _shots(view: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(len(idx),) the camera shot of each of a clip's frames: cuts since its first frame."""
    if len(idx) == 0:
        return np.zeros(0, np.int32)
    changes = np.concatenate([[0], (np.diff(view[idx].astype(np.int16)) != 0).astype(np.int32)])
    return np.cumsum(changes).astype(np.int32)


def clip_pose_rows(truth: LoadedTruth) -> list[dict]:
    """The pose verdict of every clip: kept, with all its frames (both people in each)."""
    from tasks.sources.synth_show.cameras import LAYOUT_OF_VIEW

    doc = truth.document
    view = _views(truth)
    rows = []
    for turn in _pair_turns(truth):
        frames = _frames(turn)
        idx = np.arange(frames.first, min(frames.stop, int(doc["n_frames"])))
        names = [LAYOUT_OF_VIEW[v] for v in view[idx].tolist()]
        rows.append({
            "clip_id": clip_id(truth.video_id, int(turn["index"])), "kept": True,
            "drop_reason": None,
            "n_frames": max(0, min(frames.stop, int(doc["n_frames"])) - frames.first),
            "two_person_fraction": 1.0,
            "n_shots": int(_shots(view, idx)[-1]) + 1 if len(idx) else 0,
            "short_shot_frames": 0,
            "layout": "+".join(dict.fromkeys(names)) or None,
            "closeup_frames": 0,
        })
    return rows


def word_rows(truth: LoadedTruth, show: str) -> list[dict]:
    rows = []
    position: dict[int, int] = {}
    for word in truth.document["words"]:
        turn = int(word["turn_index"])
        rows.append(WORDS.row(
            show=show, video_id=truth.video_id, clip_id=clip_id(truth.video_id, turn),
            word_index=position.get(turn, 0), word=word["text"], raw=word["raw"],
            start_s=float(word["start_s"]), end_s=float(word["end_s"]),
            speaker=word["speaker"], source=SOURCE, approximate=False,
        ))
        position[turn] = position.get(turn, 0) + 1
    return rows


def _fixed(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, width)


def pose_table(truth: LoadedTruth, show: str) -> pa.Table:
    """Both people in every frame of every clip, as an Arrow table of the `poses` schema."""
    from tasks.sources.synth_show.cameras import SPLIT

    doc, arrays = truth.document, truth.arrays
    fps, n_frames = float(doc["fps"]), int(doc["n_frames"])
    view = _views(truth)
    parts = []
    for turn in _pair_turns(truth):
        frames = _frames(turn)
        idx = np.arange(frames.first, min(frames.stop, n_frames))
        n = len(idx)
        for r, role in enumerate(ROLES):
            # every column of the declaration, by name (POSES.row refuses a missing one)
            parts.append(pa.table(POSES.row(
                show=pa.array([show] * n, pa.string()),
                video_id=pa.array([truth.video_id] * n, pa.string()),
                clip_id=pa.array([clip_id(truth.video_id, int(turn["index"]))] * n),
                frame=pa.array(idx.astype(np.int32)),
                time_s=pa.array(idx / fps),
                role=pa.array([role] * n, pa.string()),
                track_id=pa.array(np.full(n, TRACK_IDS[role], np.int32)),
                shot=pa.array(_shots(view, idx)),
                panel=pa.array(np.where(view[idx] == SPLIT, "left" if r == 0 else "right",
                                        "full").tolist(), pa.string()),
                speaking=pa.array(np.full(n, turn["speaker"] == role)),
                keypoints_2d=_fixed(arrays["keypoints_2d"][idx, r], 2 * N_KEYPOINTS),
                keypoints_3d=_fixed(arrays["keypoints_3d"][idx, r], 3 * N_KEYPOINTS),
                visibility=_fixed(arrays["visibility"][idx, r], N_KEYPOINTS),
                swap_repaired=pa.array(np.zeros(n, bool)),
                implausible=pa.array(np.zeros(n, bool)),
                source=pa.array([SOURCE] * n, pa.string()),
            )))
    return pa.concat_tables(parts)


def write_ground_truth_tables(
    episodes: Iterable[EpisodeTruth | EpisodeFiles | LoadedTruth | Path],
    settings: Settings,
    show: str | None = None,
) -> dict[str, list[WriteResult]]:
    """Write clips, words, poses and clip_poses of each episode (one partition per table).

    `show` names the `show` partition (default: the show the episodes were generated for).
    Rewriting an episode replaces its partitions (the writer is atomic per partition). An
    episode generated in memory (never rendered) also gets its `truth.json` in
    `<data root>/synth/<show>/<video_id>/`, where a rendered episode keeps its own: the
    gesture events that evaluation scores against (tasks/learning/gesture_events.py).
    """
    written: dict[str, list[WriteResult]] = {"clips": [], "words": [], "poses": [],
                                             "clip_poses": []}
    for episode in episodes:
        truth = as_loaded(episode)
        name = show or truth.show
        video = truth.video_id
        if isinstance(episode, EpisodeTruth):
            write_truth_document(truth.document, Path(synth_dir(settings, name)) / video)
        written["clips"].append(write_clips(name, video, clip_rows(truth, name), settings))
        written["words"].append(write_words(name, video, word_rows(truth, name), settings))
        poses, verdicts, _ = write_pose_outputs(name, video, pose_table(truth, name),
                                                clip_pose_rows(truth), settings)
        written["poses"].append(poses)
        written["clip_poses"].append(verdicts)
    return written


@dataclass(frozen=True)
class GroundTruthWritten:
    """What the fast mode wrote: the episodes' ids, every partition it replaced and each
    episode's truth.json (the gesture events evaluation scores against): a cached result whose
    partitions or truth files are gone or changed is rebuilt (tasks/core/caching.py)."""

    video_ids: tuple[str, ...]
    written: tuple[WriteResult, ...]
    truth_files: tuple[FileOutput, ...] = ()


def write_show_ground_truth(config: SynthShowConfig, settings: Settings, workers: int = 2
                           ) -> GroundTruthWritten:
    """The fast mode for a whole show: generate every episode's truth and write its tables.

    Nothing is rendered; returns the video ids and the partitions written.
    """
    ids: list[str] = []
    written: list[WriteResult] = []
    truth_files: list[FileOutput] = []
    for truth in tqdm(generate_truths(config, workers=workers), total=config.n_episodes,
                      desc=f"ground truth {config.show}", unit="episode", disable=None):
        for results in write_ground_truth_tables([truth], settings, config.show).values():
            written.extend(results)
        ids.append(truth.video_id)
        document = Path(synth_dir(settings, config.show)) / truth.video_id / SYNTH_TRUTH_FILE
        truth_files.append(FileOutput.of(settings, document))
    return GroundTruthWritten(tuple(ids), tuple(written), tuple(truth_files))
