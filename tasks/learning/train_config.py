"""How a model is trained (paper VI-A), apart from the training code.

No torch or MLflow import: the build, its manifest (`[train]`, `[train.model]`) and the command
line read these settings without loading either (a cached rebuild's start-up); the training
itself is `tasks.learning.train`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from models.config import Seq2SeqConfig
from storage_schemas.core.errors import ConfigError
from storage_schemas.core.skeleton import FRAMES_PER_STEP, MAX_STEPS, STEP_DIM, WORD_DIM
from storage_schemas.core.vocab import KINDS
from tasks.core.caching import canonical


def model_config(hidden_size: int = 360, num_layers: int = 1, attention: bool = False,
                 dropout: float = 0.0, word_timing: bool = False,
                 role_input: bool = False, word_onsets: bool = False,
                 prosody: bool = False) -> Seq2SeqConfig:
    """The seq2seq sizes for gesturebot's samples (paper V: 360-D words and steps, 7 steps)."""
    return Seq2SeqConfig(word_dim=WORD_DIM, step_dim=STEP_DIM, max_steps=MAX_STEPS,
                         hidden_size=hidden_size, num_layers=num_layers, attention=attention,
                         dropout=dropout, word_timing=word_timing, role_input=role_input,
                         word_onsets=word_onsets, frames_per_step=FRAMES_PER_STEP,
                         prosody=prosody)


@dataclass(frozen=True)
class TrainConfig:
    """How a model is trained; every field is logged as an MLflow param."""

    model: Seq2SeqConfig = field(default_factory=lambda: model_config())
    learning_rate: float = 0.01  # paper VI-A
    batch_size: int = 64  # paper VI-A
    # Early stopping replaces the paper's 40000 epochs: stop after `patience` epochs without a
    # validation-L improvement larger than `min_delta`.
    max_epochs: int = 300
    patience: int = 20
    min_delta: float = 1e-4
    # Not in the paper: clips the gradient norm, which keeps Adam at lr 0.01 from the LSTM
    # gradient spikes seen in early epochs. None disables it.
    grad_clip_norm: float | None = 5.0
    seed: int = 0
    # Beyond the paper (defaults = the paper's training). Scheduled sampling (Bengio et al.
    # 2015): in epoch e each decoder step takes the TRUE previous step with probability
    # teacher_forcing x (1 - (e - 1) / teacher_forcing_epochs), else its own prediction, so
    # early epochs learn the motion and later ones the free-running generation the robot runs.
    teacher_forcing: float = 0.0
    teacher_forcing_epochs: int = 50
    # Add every training sample's left/right mirror image (same words, mirrored motion).
    mirror_augment: bool = False
    # Intra-op threads while fitting. 1 by default: these small LSTM products gain little
    # from more, and on busy cores OpenMP threads spin-wait for each other (measured here:
    # 20 tiny epochs took 12-28 s with 2 threads on 2 loaded cores, 1.6-3.8 s with 1).
    num_threads: int = 1
    eval_batch_size: int = 1024
    progress: bool = True  # epochs in the run log + a Prefect progress artifact
    resume: bool = True  # continue from a checkpoint with the same run key
    # Per kind: `[train.listening]` / `[train.speaking]` (with their own `.model`) change only
    # what they name; everything else is [train]'s. Unset: the kind trains with [train].
    listening: TrainConfig | None = None
    speaking: TrainConfig | None = None

    def __post_init__(self) -> None:
        problems = []
        if not self.learning_rate > 0:
            problems.append(f"learning_rate must be > 0, got {self.learning_rate}")
        for name in ("batch_size", "max_epochs", "patience", "eval_batch_size", "num_threads"):
            if getattr(self, name) < 1:
                problems.append(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.teacher_forcing <= 1.0:
            problems.append(f"teacher_forcing must be in [0, 1], got {self.teacher_forcing}")
        if self.teacher_forcing_epochs < 1:
            problems.append("teacher_forcing_epochs must be >= 1, got "
                            f"{self.teacher_forcing_epochs}")
        if self.min_delta < 0:
            problems.append(f"min_delta must be >= 0, got {self.min_delta}")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            problems.append(f"grad_clip_norm must be > 0 or None, got {self.grad_clip_norm}")
        for kind in KINDS:
            own = getattr(self, kind)
            if own is not None and not isinstance(own, TrainConfig):
                problems.append(f"{kind} must be a TrainConfig or None, got {own!r}")
            elif own is not None and any(getattr(own, k) is not None for k in KINDS):
                problems.append(f"{kind} must not hold per-kind settings of its own "
                                f"([train.{kind}] takes the fields of [train] only)")
        if problems:
            raise ConfigError("TrainConfig: " + "; ".join(problems))

    def for_kind(self, kind: str) -> TrainConfig:
        """The settings `kind` ('listening' | 'speaking') trains with: its own per-kind
        config where one is set, else this one (either way without per-kind configs)."""
        if kind not in KINDS:
            raise ConfigError(f"kind {kind!r} is unknown: use one of {list(KINDS)}")
        own = getattr(self, kind)
        if own is not None:
            return own
        return dataclasses.replace(self, **dict.fromkeys(KINDS))

    def with_kind(self, kind: str, **changes: Any) -> TrainConfig:
        """This config with `kind`'s own settings: [train] (or its current `kind` config)
        with `changes` (fields of TrainConfig; `model=` a Seq2SeqConfig)."""
        start = self.for_kind(kind)
        return dataclasses.replace(self, **{kind: dataclasses.replace(start, **changes)})

    def teacher_probability(self, epoch: int) -> float:
        """Scheduled sampling's probability of feeding the true previous step in `epoch`."""
        return self.teacher_forcing * max(0.0, 1.0 - (epoch - 1) / self.teacher_forcing_epochs)

    def run_key_fields(self) -> dict[str, Any]:
        """The fields that change the trained model (progress/resume do not)."""
        fields = canonical(self)
        fields.pop("progress")
        fields.pop("resume")
        for kind in KINDS:  # a resolved config (`for_kind`) has none; unset keeps the keys
            if fields.get(kind) is None:
                fields.pop(kind)
        return fields
