"""Listening and speaking samples: 70-frame windows with their words (paper V, VI-A).

Per usable clip (``clip_status.usable``: kept by the speaker stage and by the pose stage,
speaker host or guest) and per normalisation method:

* **Frames**: `poses_normalized.features` (36-D per frame and person). A frame is usable for a
  person when that person has a row with ``valid=True`` in it. Windows never contain an unusable
  frame: each clip is cut into runs of consecutive usable frames (listening: both people usable;
  speaking: the speaker usable) and windows are laid inside each run. Degenerate frames are thus
  never fed to a model as if they were poses, and a dropout costs one window, not the clip. A
  run is also cut where the camera shot changes (`poses.shot`, tasks/pose/shots.py): no window
  joins two views across a camera cut.
* **Windows**: 70 frames = 7 steps x 10 frames (paper VI-A: 7 LSTM units). Inside a run of
  frames ``[a, b)`` full windows start at ``a, a + stride, ...`` while they fit. The frames after
  the last full window, from ``last + max(stride, 70)`` (so a tail never repeats frames the last
  full window already covers), or from ``a`` when the run is shorter than 70 frames, form one
  shorter window of ``(b - start) // 10`` whole steps if that is at least `min_steps`; its
  missing steps are zero-padded at the tail (paper VI-A) and `step_mask` marks the real ones.
  Frames of an incomplete last step are dropped. The default stride of 70 gives disjoint
  windows, so no frame is counted twice in an evaluation; a smaller stride gives overlapping
  windows (more, correlated samples).
* **Words**: the clip speaker's words (``words.clip_id``; a word whose `speaker` names someone
  else is left out) whose **midpoint** ``(start_s + end_s) / 2`` lies in the window's time span
  ``[start_frame, start_frame + 10 n_steps) / 25 fps``. A word crossing a window edge thus
  belongs to exactly one window, the one holding most of it. At most 7 are kept, the first 7 in
  time (`n_words_spoken` keeps the count before the cap); vectors are zero-padded at the tail,
  `word_mask` marks real words and `oov_mask` words the word model does not know (they carry the
  model's out-of-vocabulary vector, see tasks/learning/word_vectors.py).
* **Listening sample** (speaker's words + speaker's steps -> listener's steps): every window;
  ``min_words_listening`` defaults to 0 because listeners react to pauses too.
  **Speaking sample** (speaker's words -> speaker's steps): windows with at least
  ``min_words_speaking`` words (default 1: a window without words has no input at all).
* **Learning target** (paper Table III): each row stores `target_role` (the listener for
  listening samples, the speaker for speaking samples). Samples for both roles are always
  built; training picks host, guest or both with `select_learning_target`.
* **Split** by video (`tasks.core.splits.split_of`); the word model must have been trained on the
  same split (its training videos only), otherwise the build is refused.

Rows are written per (method, kind, show, video_id) partition. A video without samples of a
kind has no partition, and partitions left from an earlier build that this build did not
write (a video removed, or one that lost its samples) are deleted, so a rebuild reflects
exactly the current inputs.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import polars as pl
import pyarrow as pa
from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE
from tqdm import tqdm

from storage_schemas import get_table, io, views
from storage_schemas.core import ids
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, FRAME_DIM, FRAMES_PER_STEP, MAX_STEPS, WORD_DIM
from storage_schemas.core.vocab import (
    BOTH,
    KINDS,
    LEARNING_TARGETS,
    LISTENING,
    METHODS,
    ROLES,
    SPEAKING,
)
from tasks.core.caching import stage_cache
from tasks.core.retries import transient_only
from tasks.core.splits import SplitConfig, split_of
from tasks.gesture.packing import pack_steps
from tasks.learning.word_vectors import WordLookup, WordModel, load_word_lookup, located

log = logging.getLogger(__name__)

WINDOW_FRAMES = MAX_STEPS * FRAMES_PER_STEP  # 70 (paper VI-A)
SAMPLES = get_table("samples")
Frame = TypeVar("Frame", pl.DataFrame, pl.LazyFrame)


@dataclass(frozen=True)
class SampleConfig:
    """How windows are cut and which samples are kept."""

    methods: tuple[str, ...] = METHODS
    kinds: tuple[str, ...] = KINDS
    # 70 = one window length: disjoint windows (no frame in two samples of a split).
    stride_frames: int = WINDOW_FRAMES
    # The paper zero-pads any shorter sequence; 1 keeps every tail with one whole step.
    min_steps: int = 1
    min_words_listening: int = 0
    min_words_speaking: int = 1
    split: SplitConfig = field(default_factory=SplitConfig)

    def __post_init__(self) -> None:
        problems = []
        if not self.methods or set(self.methods) - set(METHODS):
            problems.append(f"methods={self.methods} must be a non-empty subset of {METHODS}")
        if not self.kinds or set(self.kinds) - set(KINDS):
            problems.append(f"kinds={self.kinds} must be a non-empty subset of {KINDS}")
        if self.stride_frames < 1:
            problems.append(f"stride_frames={self.stride_frames} must be >= 1")
        if not 1 <= self.min_steps <= MAX_STEPS:
            problems.append(f"min_steps={self.min_steps} must lie in [1, {MAX_STEPS}]")
        for name in ("min_words_listening", "min_words_speaking"):
            if not 0 <= getattr(self, name) <= MAX_STEPS:
                problems.append(f"{name}={getattr(self, name)} must lie in [0, {MAX_STEPS}]")
        if problems:
            raise ConfigError("SampleConfig: " + "; ".join(problems))


@dataclass(frozen=True)
class SampleCount:
    method: str
    kind: str
    split: str
    n: int


@dataclass(frozen=True)
class SamplesResult:
    """What a build wrote: rows per (method, kind, split) and the partitions touched."""

    show: str
    word_model_id: str
    counts: tuple[SampleCount, ...]
    partitions_written: int
    partitions_deleted: int
    written: tuple[io.WriteResult, ...] = ()  # the partitions replaced (the cache's outputs)

    @property
    def total(self) -> int:
        return sum(c.n for c in self.counts)


def target_roles(learning_target: str) -> tuple[str, ...]:
    """Roles whose motion is learned for a learning target (paper Table III)."""
    if learning_target not in LEARNING_TARGETS:
        raise ConfigError(
            f"learning target {learning_target!r} must be one of {LEARNING_TARGETS}"
        )
    return ROLES if learning_target == BOTH else (learning_target,)


def select_learning_target(samples: Frame, learning_target: str) -> Frame:
    """The samples whose target is `learning_target`'s motion (host, guest or both)."""
    return samples.filter(pl.col("target_role").is_in(target_roles(learning_target)))


def usable_runs(usable: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[a, b)`` of True in a boolean array."""
    padded = np.concatenate([[False], usable.astype(bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def split_at_shots(runs: list[tuple[int, int]], shot: np.ndarray | None
                   ) -> list[tuple[int, int]]:
    """The runs cut wherever the camera shot changes: no window spans a camera cut."""
    if shot is None:
        return runs
    out = []
    for a, b in runs:
        edges = (a + 1 + np.flatnonzero(np.diff(shot[a:b]))).tolist()
        bounds = [a, *edges, b]
        out.extend(zip(bounds[:-1], bounds[1:], strict=True))
    return [(int(a), int(b)) for a, b in out]


def windows_in_run(start: int, stop: int, config: SampleConfig) -> list[tuple[int, int]]:
    """(start_frame, n_steps) of the windows inside the usable frames ``[start, stop)``."""
    windows = []
    position = start
    while position + WINDOW_FRAMES <= stop:
        windows.append((position, MAX_STEPS))
        position += config.stride_frames
    tail = windows[-1][0] + max(config.stride_frames, WINDOW_FRAMES) if windows else start
    n_steps = (stop - tail) // FRAMES_PER_STEP if tail < stop else 0
    if n_steps >= config.min_steps:
        windows.append((tail, n_steps))
    return windows


def words_in_span(midpoints_s: np.ndarray, start_s: float, end_s: float) -> np.ndarray:
    """Indices of the words whose midpoint lies in [start_s, end_s), in input order."""
    return np.flatnonzero((midpoints_s >= start_s) & (midpoints_s < end_s))


def words_in_window(midpoints_s: np.ndarray, start_frame: int, n_steps: int) -> np.ndarray:
    """Indices of the words whose midpoint lies in the window's time span, in input order."""
    return words_in_span(midpoints_s, start_frame / FPS,
                         (start_frame + n_steps * FRAMES_PER_STEP) / FPS)


@dataclass(frozen=True, eq=False)
class WindowWords:
    """The words of one window as a model takes them (paper V-A: at most 7 words per window)."""

    indices: np.ndarray  # (k,) indices of the kept words into the clip's word list, k <= 7
    n_spoken: int  # words whose midpoint lies in the window (before the cut to 7)
    vectors: np.ndarray  # (7, 360) float32, zero-padded
    mask: np.ndarray  # (7,) True for a real word
    oov: np.ndarray  # (7,) True for a word the word model did not know


def window_words(vectors: np.ndarray, oov: np.ndarray, midpoints_s: np.ndarray,
                 start_frame: int, n_steps: int) -> WindowWords:
    """The one word assignment of samples and synthesis: a word belongs to the window its
    midpoint falls in; the first 7 (in time order) are kept.

    `vectors` (n, 360) / `oov` (n,) embed the clip's words in time order, `midpoints_s` (n,)
    their midpoints on the same clock as `start_frame / FPS`.
    """
    spoken = words_in_window(midpoints_s, start_frame, n_steps)
    kept = spoken[:MAX_STEPS]
    word_vectors = np.zeros((MAX_STEPS, WORD_DIM), dtype=np.float32)
    word_vectors[: len(kept)] = vectors[kept]
    oov_mask = np.zeros(MAX_STEPS, dtype=bool)
    oov_mask[: len(kept)] = oov[kept]
    return WindowWords(kept, len(spoken), word_vectors, np.arange(MAX_STEPS) < len(kept),
                       oov_mask)


@dataclass(frozen=True, eq=False)
class ClipFrames:
    """One clip's features per role on a dense frame grid starting at `first_frame`."""

    clip_id: str
    first_frame: int
    features: dict[str, np.ndarray]  # role -> (n_frames, 36) float32, zeros where unusable
    usable: dict[str, np.ndarray]  # role -> (n_frames,) bool: row present and valid
    # (n_frames,) the camera shot of each frame (`poses.shot`); None: one shot
    shot: np.ndarray | None = None

    @classmethod
    def from_rows(cls, rows: pl.DataFrame) -> ClipFrames:
        """From one clip's `poses_normalized` rows of one method."""
        clip_id = rows.item(0, "clip_id")
        frames = rows.get_column("frame").to_numpy()
        first = int(frames.min())
        n_frames = int(frames.max()) - first + 1
        features, usable = {}, {}
        for role in ROLES:
            part = rows.filter(pl.col("role") == role)
            feats = np.zeros((n_frames, FRAME_DIM), dtype=np.float32)
            ok = np.zeros(n_frames, dtype=bool)
            if part.height:
                offsets = part.get_column("frame").to_numpy() - first
                valid = part.get_column("valid").to_numpy().astype(bool)
                feats[offsets[valid]] = part.get_column("features").to_numpy()[valid]
                ok[offsets[valid]] = True
            features[role], usable[role] = feats, ok
        shot = None
        if "shot" in rows.columns:
            shot = np.zeros(n_frames, dtype=np.int32)
            shot[frames - first] = rows.get_column("shot").fill_null(0).to_numpy()
        return cls(clip_id, first, features, usable, shot)

    def steps(self, role: str, start_frame: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """(7, 360) steps and (7,) mask of `role` for the window (zero-padded)."""
        offset = start_frame - self.first_frame
        frames = self.features[role][offset: offset + n_steps * FRAMES_PER_STEP]
        try:
            steps, mask = pack_steps(frames, max_steps=MAX_STEPS,
                                     frames_per_step=FRAMES_PER_STEP)
        except InputError as exc:
            raise InputError(f"clip {self.clip_id}, {role}, frames {start_frame}.."
                             f"{start_frame + len(frames) - 1}: {exc}") from None
        return steps, mask


@dataclass(frozen=True)
class VideoContext:
    """What every sample of one video shares."""

    method: str
    show: str
    video_id: str
    split: str
    word_model_id: str


def _clip_words(words: pl.DataFrame, clip_id: str, speaker: str) -> pl.DataFrame:
    return (
        words.filter((pl.col("clip_id") == clip_id)
                     & (pl.col("speaker").is_null() | (pl.col("speaker") == speaker)))
        .sort("start_s", "word_index")
    )


def clip_samples(
    clip: dict[str, Any],
    frames: ClipFrames,
    words: pl.DataFrame,
    lookup: WordLookup,
    context: VideoContext,
    config: SampleConfig,
) -> dict[str, list[dict[str, Any]]]:
    """Rows per kind for one clip (`words`: the clip speaker's words, in time order)."""
    speaker = clip["speaker"]
    listener = next(r for r in ROLES if r != speaker)
    tokens = words.get_column("word").to_list()
    midpoints = ((words.get_column("start_s") + words.get_column("end_s")) / 2).to_numpy()
    vectors, oov = lookup.embed(tokens)
    needs = {LISTENING: frames.usable[speaker] & frames.usable[listener],
             SPEAKING: frames.usable[speaker]}
    min_words = {LISTENING: config.min_words_listening,
                 SPEAKING: config.min_words_speaking}
    out: dict[str, list[dict[str, Any]]] = {kind: [] for kind in config.kinds}
    for kind in config.kinds:
        for run_start, run_stop in split_at_shots(usable_runs(needs[kind]), frames.shot):
            first = frames.first_frame
            for start, n_steps in windows_in_run(first + run_start, first + run_stop, config):
                chosen = window_words(vectors, oov, midpoints, start, n_steps)
                if chosen.n_spoken < min_words[kind]:
                    continue
                kept = chosen.indices
                speaker_steps, step_mask = frames.steps(speaker, start, n_steps)
                if kind == LISTENING:
                    target, _ = frames.steps(listener, start, n_steps)
                    inputs: np.ndarray | None = speaker_steps
                else:
                    target, inputs = speaker_steps, None
                out[kind].append(SAMPLES.row(
                    method=context.method, kind=kind, show=context.show,
                    video_id=context.video_id,
                    sample_id=ids.sample_id(clip["clip_id"], start),
                    clip_id=clip["clip_id"], start_frame=start,
                    start_s=start / FPS,
                    end_s=(start + n_steps * FRAMES_PER_STEP) / FPS,
                    split=context.split, speaker_role=speaker,
                    target_role=listener if kind == LISTENING else speaker,
                    words=[tokens[i] for i in kept], n_words=len(kept),
                    n_words_spoken=chosen.n_spoken, n_steps=n_steps,
                    word_vectors=chosen.vectors, word_mask=chosen.mask,
                    oov_mask=chosen.oov,
                    input_steps=inputs, target_steps=target, step_mask=step_mask,
                    word_model_id=context.word_model_id,
                ))
    return out


def samples_table(rows: Sequence[dict[str, Any]]) -> pa.Table:
    """Rows -> an Arrow table in the samples schema (arrays stored flattened, row-major)."""
    columns = {}
    for column in SAMPLES.columns:
        values = [row[column.name] for row in rows]
        kind = column.type
        if pa.types.is_fixed_size_list(kind) and pa.types.is_floating(kind.value_type):
            present = [v for v in values if v is not None]
            if len(present) == len(values) and values:
                flat = pa.array(np.stack(values).reshape(-1), type=kind.value_type)
                columns[column.name] = pa.FixedSizeListArray.from_arrays(flat, kind.list_size)
                continue
            values = [None if v is None else v.reshape(-1).tolist() for v in values]
        elif pa.types.is_fixed_size_list(kind):
            values = [v.tolist() for v in values]
        columns[column.name] = pa.array(values, type=kind)
    return pa.table(columns)


def video_samples(
    clips: pl.DataFrame,
    words: pl.DataFrame,
    poses: pl.DataFrame,
    lookup: WordLookup,
    context: VideoContext,
    config: SampleConfig,
    shots: pl.DataFrame | None = None,
) -> dict[str, pa.Table]:
    """Samples per kind for one video and method (inputs: that video's rows only).

    shots: (clip_id, frame, shot) of the video's `poses`: windows never span a camera cut.
    """
    rows: dict[str, list[dict[str, Any]]] = {kind: [] for kind in config.kinds}
    if shots is not None and shots.height and poses.height and "shot" not in poses.columns:
        poses = poses.join(shots, on=["clip_id", "frame"], how="left")
    kept = clips.filter(pl.col("usable") & pl.col("speaker").is_in(ROLES)).sort("clip_index")
    by_clip = poses.partition_by("clip_id", as_dict=True) if poses.height else {}
    for clip in kept.iter_rows(named=True):
        clip_poses = by_clip.get((clip["clip_id"],))
        if clip_poses is None:
            continue
        made = clip_samples(clip, ClipFrames.from_rows(clip_poses),
                            _clip_words(words, clip["clip_id"], clip["speaker"]),
                            lookup, context, config)
        for kind, clip_rows in made.items():
            rows[kind].extend(clip_rows)
    return {kind: samples_table(kind_rows) for kind, kind_rows in rows.items()}


def video_shots(settings: Settings, show: str, video_id: str) -> pl.DataFrame:
    """(clip_id, frame, shot) of one video's `poses`: the camera shot of every frame."""
    if not io.exists("poses", settings):
        return pl.DataFrame(schema={"clip_id": pl.String, "frame": pl.Int32, "shot": pl.Int32})
    return (io.scan("poses", settings)
            .filter((pl.col("show") == show) & (pl.col("video_id") == video_id))
            .select("clip_id", "frame", "shot").unique(["clip_id", "frame"]).collect())


def _existing_partitions(settings: Settings, show: str) -> set[tuple[str, str, str]]:
    """(method, kind, video_id) of the show's samples partitions in the table."""
    return {(p["method"], p["kind"], p["video_id"])
            for p in io.partitions(SAMPLES, settings, show=show)}


def check_word_model(word_model: WordModel, config: SampleConfig) -> None:
    """Refuse a word model trained on another split (val/test words would have shaped it)."""
    if word_model.config.split != config.split:
        raise ConfigError(
            f"word model {word_model.model_id} was trained on split {word_model.config.split} "
            f"but the samples use {config.split}: retrain the word vectors with the samples' "
            "SplitConfig, or the vectors would have seen validation/test transcripts"
        )


def build_samples(
    settings: Settings, show: str, word_model: WordModel, config: SampleConfig = SampleConfig()
) -> SamplesResult:
    """Write the show's samples for every configured method and kind; return the counts."""
    check_word_model(word_model, config)
    lookup = load_word_lookup(located(word_model, settings))
    clips_all = views.clip_status(settings).filter(pl.col("show") == show).collect()
    if clips_all.is_empty():
        raise InputError(f"show {show!r} has no clips: run the segmentation stage first")
    videos = sorted(clips_all.get_column("video_id").unique().to_list())
    normalized = io.scan("poses_normalized", settings).filter(pl.col("show") == show)
    for method in config.methods:
        if not normalized.filter(pl.col("method") == method).select(pl.len()).collect().item():
            raise InputError(
                f"show {show!r} has no poses_normalized rows for method {method!r}: run "
                "normalize_poses for it, or leave it out of SampleConfig.methods"
            )
    counts: dict[tuple[str, str, str], int] = {}
    current: set[tuple[str, str, str]] = set()  # (method, kind, video_id) written now
    written: list[io.WriteResult] = []
    for video_id in tqdm(videos, desc=f"samples {show}", unit="video", disable=None):
        split = split_of(video_id, config.split)
        clips = clips_all.filter(pl.col("video_id") == video_id)
        words = io.read("words", settings, show=show, video_id=video_id)
        shots = video_shots(settings, show, video_id)
        for method in config.methods:
            poses = io.read("poses_normalized", settings, method=method, show=show,
                            video_id=video_id)
            context = VideoContext(method, show, video_id, split, word_model.model_id)
            for kind, table in video_samples(clips, words, poses, lookup, context,
                                             config, shots).items():
                key = (method, kind, split)
                counts[key] = counts.get(key, 0) + table.num_rows
                if table.num_rows:
                    written.append(io.write_partition(SAMPLES, table, settings, method=method,
                                                      kind=kind, show=show, video_id=video_id))
                    current.add((method, kind, video_id))
    stale = {p for p in _existing_partitions(settings, show)
             if p[0] in config.methods and p[1] in config.kinds and p not in current}
    for method, kind, video_id in sorted(stale):
        io.delete_partition(SAMPLES, settings, method=method, kind=kind, show=show,
                            video_id=video_id)
    return SamplesResult(
        show=show, word_model_id=word_model.model_id,
        counts=tuple(SampleCount(m, k, s, n) for (m, k, s), n in sorted(counts.items())),
        partitions_written=len(written), partitions_deleted=len(stale), written=tuple(written),
    )


@dataclass(frozen=True)
class UsableClips:
    """How many of a show's clips both stages kept, and why the others were dropped."""

    show: str
    clips: int
    usable: int
    drop_reasons: tuple[tuple[str, int], ...]  # (reason, clips), most frequent first

    def message(self) -> str:
        reasons = ", ".join(f"{reason}: {n}" for reason, n in self.drop_reasons) or "none"
        return (f"show {self.show}: {self.usable} of {self.clips} clips usable; dropped: "
                f"{reasons}")


def usable_clips(settings: Settings, show: str) -> UsableClips:
    """The show's usable clips (kept by the speaker and pose stages) and the drop reasons."""
    status = views.clip_status(settings).filter(pl.col("show") == show).collect()
    reason = (pl.when(~pl.col("kept")).then(pl.col("drop_reason"))
              .otherwise(pl.col("pose_drop_reason").fill_null("not judged by the pose stage")))
    dropped = (status.filter(~pl.col("usable")).select(reason.alias("reason"))
               .group_by("reason").len().sort(["len", "reason"], descending=[True, False]))
    return UsableClips(show, status.height, int(status.get_column("usable").sum()),
                       tuple((r, int(n)) for r, n in dropped.iter_rows()))


@task(name="count_usable_clips", retry_condition_fn=transient_only, retries=2,
      retry_delay_seconds=[1, 10], cache_policy=NO_CACHE)
def count_usable_clips(settings: Settings, show: str) -> UsableClips:
    """Stage: are there clips to learn from? All dropped is a warning with the reasons."""
    result = usable_clips(settings, show)
    if result.usable:
        get_run_logger().info(result.message())
    else:
        get_run_logger().warning("%s: nothing to learn from, the show-level stages are "
                                 "skipped", result.message())
    return result


def remove_samples(show: str, video_id: str, settings: Settings) -> int:
    """Remove a withdrawn video's samples, every method and kind at once; rows removed."""
    return io.delete_where(SAMPLES, settings, show=show, video_id=video_id)


@task(name="build_samples", retry_condition_fn=transient_only,
      retries=2, retry_delay_seconds=[1, 10],
      **stage_cache(tables={"clips": ("show",), "clip_poses": ("show",), "words": ("show",),
                            "poses_normalized": ("show",), "poses": ("show",)}))
def build_samples_task(
    settings: Settings, show: str, word_model: WordModel, config: SampleConfig = SampleConfig()
) -> SamplesResult:
    """Build the show's listening/speaking samples from its clips, words and normalised poses."""
    logger = get_run_logger()
    result = build_samples(settings, show, word_model, config)
    for count in result.counts:
        logger.info("%s %s %s: %d samples", count.method, count.kind, count.split, count.n)
    logger.info("show %s: %d samples in %d partitions (%d stale partitions removed)",
                show, result.total, result.partitions_written, result.partitions_deleted)
    return result
