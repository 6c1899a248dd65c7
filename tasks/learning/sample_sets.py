"""Samples as tensors: one show's train/val/test windows for a kind, method and target.

Shared by training, evaluation and the registry's re-scoring of a champion (one reader).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import polars as pl
import torch
from torch import Tensor, nn

from models.metrics import keypoint_view
from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import (
    FPS,
    FRAMES_PER_STEP,
    MAX_STEPS,
    N_KEYPOINTS,
    SKELETON,
    STEP_DIM,
    WORD_DIM,
)
from storage_schemas.core.vocab import (
    KINDS,
    LEARNING_TARGETS,
    LISTENING,
    METHODS,
    ROLES,
    SPLITS,
    VECTOR,
)
from tasks.core.splits import SplitConfig, videos_needed
from tasks.learning.prosody import sample_prosody
from tasks.learning.samples import select_learning_target, words_in_span

# The samples' default split (build_samples' SampleConfig.split): for the refusal's advice.
SPLIT = SplitConfig()


@dataclass(frozen=True)
class SampleSet:
    """Samples as tensors: N samples, T = 7 steps, W = 360 word dims, S = 360 step dims."""

    sample_ids: tuple[str, ...]
    word_vectors: Tensor  # (N, T, W) float32
    word_mask: Tensor  # (N, T) bool
    input_steps: Tensor | None  # (N, T, S) float32, the speaker's steps (listening only)
    step_mask: Tensor  # (N, T) bool
    target_steps: Tensor  # (N, T, S) float32
    # (N, T) int64: the step each kept word's midpoint falls in (-1 for padding), from the
    # `words` table; None where the show's words are not at hand (a model with word timing,
    # `Seq2SeqConfig.word_timing`, refuses such samples).
    word_steps: Tensor | None = None
    # (N,) int64: whose motion the target is, the index of `target_role` in vocab.ROLES
    # (0 host, 1 guest; a role-input model reads it, `Seq2SeqConfig.role_input`)
    roles: Tensor | None = None
    # (N, T, 2) float32: each kept word's start and end in frames from the window's first
    # frame (-1 for padding), from the `words` table like `word_steps` (a model with word
    # onsets, `Seq2SeqConfig.word_onsets`, reads it); None where the words are not at hand.
    word_times: Tensor | None = None
    # (N, T, PROSODY_DIM) float32: each step's pitch and energy from the video's sound
    # (tasks/learning/prosody.py; all zero where the sound is not decoded), loaded only for a
    # model with prosody input (`Seq2SeqConfig.prosody`); None otherwise.
    prosody: Tensor | None = None

    def __len__(self) -> int:
        return len(self.sample_ids)

    def take(self, index: Tensor) -> SampleSet:
        """The samples at `index` (1-D int64), in that order."""
        ids = tuple(self.sample_ids[i] for i in index.tolist())
        return SampleSet(ids, self.word_vectors[index], self.word_mask[index],
                         None if self.input_steps is None else self.input_steps[index],
                         self.step_mask[index], self.target_steps[index],
                         None if self.word_steps is None else self.word_steps[index],
                         None if self.roles is None else self.roles[index],
                         None if self.word_times is None else self.word_times[index],
                         None if self.prosody is None else self.prosody[index])

    def batches(self, size: int) -> Iterator[SampleSet]:
        for start in range(0, len(self), size):
            yield self.take(torch.arange(start, min(start + size, len(self))))

    def fingerprint(self) -> str:
        """Content hash of ids, inputs and targets: "the same test set" means equal prints."""
        digest = hashlib.sha256("\n".join(self.sample_ids).encode())
        for tensor in (self.word_vectors, self.word_mask, self.input_steps, self.step_mask,
                       self.target_steps):
            if tensor is not None:
                digest.update(tensor.contiguous().numpy().tobytes())
        return digest.hexdigest()



def check_choices(kind: str, method: str, learning_target: str) -> None:
    """Raise ConfigError unless kind/method/learning_target are known values."""
    for what, value, allowed in (("kind", kind, KINDS), ("method", method, METHODS),
                                 ("learning_target", learning_target, LEARNING_TARGETS)):
        if value not in allowed:
            raise ConfigError(f"{what} {value!r} is unknown: use one of {list(allowed)}")


def _steps(frame: pl.DataFrame, column: str, dim: int) -> Tensor:
    values = np.asarray(frame.get_column(column).to_numpy(), dtype=np.float32)
    return torch.from_numpy(values.reshape(len(frame), MAX_STEPS, dim).copy())


def _mask(frame: pl.DataFrame, column: str) -> Tensor:
    values = np.asarray(frame.get_column(column).to_numpy(), dtype=bool).reshape(len(frame),
                                                                                 MAX_STEPS)
    mask = torch.from_numpy(values.copy())
    # The encoders treat padding as a tail (paper VI-A: "zero-paddings ... to their tails").
    gaps = (mask[:, 1:] & ~mask[:, :-1]).any(dim=1)
    if gaps.any():
        bad = frame.get_column("sample_id").filter(pl.Series(gaps.numpy())).head(3).to_list()
        raise InputError(f"samples: {column} must be valid steps first, then padding; samples "
                         f"{bad} have a gap: rebuild them with build_samples")
    return mask


def to_sample_set(frame: pl.DataFrame, kind: str, word_steps: Tensor | None = None,
                  word_times: Tensor | None = None,
                  prosody: Tensor | None = None) -> SampleSet:
    """`samples` rows (one kind) as tensors, in the frame's row order."""
    return SampleSet(
        sample_ids=tuple(frame.get_column("sample_id").to_list()),
        word_vectors=_steps(frame, "word_vectors", WORD_DIM),
        word_mask=_mask(frame, "word_mask"),
        input_steps=_steps(frame, "input_steps", STEP_DIM) if kind == LISTENING else None,
        step_mask=_mask(frame, "step_mask"),
        target_steps=_steps(frame, "target_steps", STEP_DIM),
        word_steps=word_steps,
        roles=torch.tensor([ROLES.index(r) for r in frame.get_column("target_role").to_list()],
                           dtype=torch.int64),
        word_times=word_times,
        prosody=prosody,
    )


def window_word_steps(frame: pl.DataFrame, words: pl.DataFrame) -> Tensor | None:
    """(N, 7) int64: the step of each sample's kept words (-1 for padding), or None.

    A sample's words are its clip speaker's words whose midpoint lies in the window, the
    first 7 in time (`samples.window_words`); the step of a word is the 10-frame step its
    midpoint falls in. `words`: the `words` rows of the samples' clips. None when any
    sample's words are not found there as the sample lists them (words rebuilt since).
    """
    timing = window_word_timing(frame, words)
    return None if timing is None else timing[0]


def window_word_timing(frame: pl.DataFrame, words: pl.DataFrame
                       ) -> tuple[Tensor, Tensor] | None:
    """`window_word_steps` (N, 7) and each kept word's (start, end) in frames from the
    window's first frame, (N, 7, 2) float32 (-1 for padding); None as there."""
    times = np.full((len(frame), MAX_STEPS, 2), -1.0, dtype=np.float32)
    if not len(frame):
        return torch.zeros(0, MAX_STEPS, dtype=torch.int64), torch.from_numpy(times)
    words = words.with_columns(((pl.col("start_s") + pl.col("end_s")) / 2).alias("_mid"))
    by_clip = {key[0]: group.sort("start_s", "word_index")
               for key, group in words.group_by("clip_id")}
    steps = np.full((len(frame), MAX_STEPS), -1, dtype=np.int64)
    columns = ("clip_id", "start_s", "end_s", "speaker_role", "words")
    for row, (clip_id, start_s, end_s, speaker, kept) in enumerate(frame.select(columns)
                                                                    .iter_rows()):
        if not kept:
            continue
        clip = by_clip.get(clip_id)
        if clip is None:
            return None
        clip = clip.filter(pl.col("speaker").is_null() | (pl.col("speaker") == speaker))
        mid = clip.get_column("_mid").to_numpy()
        inside = words_in_span(mid, start_s, end_s)[:MAX_STEPS]
        if clip.get_column("word").gather(inside).to_list() != list(kept):
            return None
        steps[row, :len(inside)] = np.floor((mid[inside] - start_s) * FPS
                                            / FRAMES_PER_STEP + 1e-9).astype(np.int64)
        for column, name in enumerate(("start_s", "end_s")):
            times[row, :len(inside), column] = (clip.get_column(name).to_numpy()[inside]
                                                - start_s) * FPS
    return torch.from_numpy(np.clip(steps, -1, MAX_STEPS - 1)), torch.from_numpy(times)


def load_samples(
    settings: Settings, show: str, kind: str, method: str, learning_target: str,
    version: int | None = None, prosody: bool = False,
) -> dict[str, SampleSet]:
    """The train/val/test samples of one show, kind, method and learning target, by split.

    `version`: the `samples` table as of that version (a model's lineage); None: the current.
    `prosody`: also each step's pitch and energy (`SampleSet.prosody`, from the videos' sound).
    """
    check_choices(kind, method, learning_target)
    frame = io.scan("samples", settings, version=version).filter(
        (pl.col("show") == show) & (pl.col("kind") == kind) & (pl.col("method") == method)
    )
    rows = select_learning_target(frame, learning_target).sort("sample_id").collect()
    words = _clip_words(settings, show, rows)
    splits = {}
    for split in SPLITS:
        part = rows.filter(pl.col("split") == split)
        timing = None if words is None else window_word_timing(part, words)
        splits[split] = to_sample_set(
            part, kind, *(timing or (None, None)),
            prosody=sample_prosody(settings, show, part) if prosody else None)
    if not len(splits["train"]):
        raise InputError(
            f"samples: no training samples for show={show!r}, kind={kind!r}, method={method!r}, "
            f"learning_target={learning_target!r} ({rows.height} rows in other splits): run "
            "build_samples for this show first"
        )
    empty = [split for split in SPLITS if not len(splits[split])]
    if empty:
        # Refused before training: a model with no validation (early stopping, model choice)
        # or no test samples (the paper's tables) cannot be judged.
        videos = {split: rows.filter(pl.col("split") == split).get_column("video_id")
                  .n_unique() for split in SPLITS}
        raise InputError(
            f"samples of show={show!r}, kind={kind!r}, method={method!r}: the "
            f"{' and '.join(empty)} split(s) are empty (videos per split: {videos}). Videos "
            "are split by a hash of "
            f"their id (default fractions {SPLIT.train}/{SPLIT.val}/{SPLIT.test}), so a show "
            f"needs about {videos_needed(SPLIT)} usable videos for validation and test to both "
            "get one (90% chance); add videos to the manifest or change the SplitConfig")
    return splits


def _clip_words(settings: Settings, show: str, rows: pl.DataFrame) -> pl.DataFrame | None:
    """The `words` rows of the samples' clips (for their timing), or None without a table."""
    try:
        scan = io.scan("words", settings)
    except (InputError, FileNotFoundError, OSError):
        return None
    clips = rows.get_column("clip_id").unique().to_list()
    try:
        return scan.filter((pl.col("show") == show) & pl.col("clip_id").is_in(clips)).select(
            "clip_id", "word_index", "word", "start_s", "end_s", "speaker").collect()
    except (pl.exceptions.PolarsError, OSError):
        return None


def mirror_steps(steps: Tensor, method: str) -> Tensor:
    """Mirror image of (N, T, S) steps in the normalised representation `method`.

    Both people are in their own rotated body frame (paper IV-D), so a mirror image swaps every
    left_*/right_* keypoint and reflects x: -x for vector normalisation, 1 - x for
    individual/global (coordinates in [0, 1]). All-zero frames (padding) stay zero.
    """
    if method not in METHODS:
        raise ConfigError(f"method {method!r} is unknown: use one of {list(METHODS)}")
    keypoints = keypoint_view(steps, N_KEYPOINTS)  # (N, T, 10, 12, 3)
    keypoints = keypoints[..., SKELETON.mirror_indices, :].clone()
    present = keypoints.flatten(-2).abs().sum(-1, keepdim=True) > 0  # (N, T, 10, 1)
    x = keypoints[..., 0]
    x_mirrored = -x if method == VECTOR else 1.0 - x
    keypoints[..., 0] = torch.where(present, x_mirrored, x)
    return keypoints.reshape(steps.shape)


def mirrored(samples: SampleSet, method: str) -> SampleSet:
    """The samples' mirror images (left/right swapped): the same words, mirrored motion."""
    return SampleSet(
        tuple(f"{i}~mirror" for i in samples.sample_ids), samples.word_vectors,
        samples.word_mask,
        None if samples.input_steps is None else mirror_steps(samples.input_steps, method),
        samples.step_mask, mirror_steps(samples.target_steps, method), samples.word_steps,
        samples.roles, samples.word_times, samples.prosody)


def concatenated(first: SampleSet, second: SampleSet) -> SampleSet:
    """`first` followed by `second`."""
    def cat(a: Tensor | None, b: Tensor | None) -> Tensor | None:
        return None if a is None or b is None else torch.cat([a, b])

    return SampleSet(first.sample_ids + second.sample_ids,
                     cat(first.word_vectors, second.word_vectors),
                     cat(first.word_mask, second.word_mask),
                     cat(first.input_steps, second.input_steps),
                     cat(first.step_mask, second.step_mask),
                     cat(first.target_steps, second.target_steps),
                     cat(first.word_steps, second.word_steps),
                     cat(first.roles, second.roles),
                     cat(first.word_times, second.word_times),
                     cat(first.prosody, second.prosody))


def predict(model: nn.Module, batch: SampleSet, teacher: Tensor | None = None) -> Tensor:
    """The model's steps (B, T, S) for a batch, with the inputs its kind takes.

    `teacher` (B, T) bool: scheduled sampling in training (models.seq2seq.KeypointDecoder).
    """
    extra: dict[str, Tensor] = ({} if teacher is None
                                else {"targets": batch.target_steps, "teacher": teacher})
    for setting, name, timing in (("word_timing", "word_steps", batch.word_steps),
                                  ("word_onsets", "word_times", batch.word_times)):
        if getattr(model.config, setting, False):
            if timing is None:
                raise InputError(
                    f"a model with {setting.replace('_', ' ')} needs each word's time: the "
                    "samples' words were not found in the `words` table as the samples list "
                    "them; rebuild the samples (build_samples) of this show")
            extra[name] = timing
    if getattr(model.config, "prosody", False):
        if batch.prosody is None:
            raise InputError("a model with prosody input needs each step's prosody: load the "
                             "samples with load_samples(..., prosody=True)")
        extra["prosody"] = batch.prosody
    if getattr(model.config, "role_input", False):
        if batch.roles is None:
            raise InputError("a model with role input needs each sample's target_role")
        extra["role"] = batch.roles
    if model.KIND == LISTENING:
        if batch.input_steps is None:
            raise InputError("a listening model needs the speaker's input_steps")
        return model(batch.word_vectors, batch.word_mask, batch.input_steps, batch.step_mask,
                     **extra)
    return model(batch.word_vectors, batch.word_mask, **extra)


@torch.inference_mode()
def predict_all(model: nn.Module, samples: SampleSet, batch_size: int = 1024) -> Tensor:
    """Predictions (N, T, S) for every sample, in eval mode."""
    model.eval()
    return torch.cat([predict(model, batch) for batch in samples.batches(batch_size)])
