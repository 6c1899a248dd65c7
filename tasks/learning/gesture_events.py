"""Gesture-level truth: does a predictor's motion hold the right gesture at the right time?

Beyond the paper's L and S_c (VI-B), which compare a window with its truth frame by frame. On a
show whose ground truth records every gesture that happened (the Synth Show writes
``<data root>/synth/<show>/<video_id>/truth.json``, rendered and fast-mode episodes alike:
which rule fired, for whom, from when to when), each window's events are known:

- an event belongs to a window when it is the target person's (`samples.target_role`), its
  **time** (the midpoint of its span: the held stroke of a pose gesture, the peak of a nod,
  shake or beat) lies in the window's valid frames, and it is a moment rather than a posture
  held for a turn (`lean_in`, `attend_lean` are left out: `POSTURE_RULES`);
- an event detector (`models/events.py`) is trained on the **training split's true motion**
  and those events, seeded and deterministic; its threshold is the one with the best F1 on the
  validation split's true motion;
- it is applied to the test windows of the model, of every baseline and of the truth itself
  (the detector's own ceiling): per rule and over all rules, recall, precision and timing
  error (mean |time difference|) of detections paired with true events within
  `tolerance_s` (0.4 s, one step of the models).

The fitted detector is cached in ``<data root>/models/events/<key>/`` (the key hashes the
training and validation truth, the config and this code), so every variant trained on one
split is judged by the same detector.

A show without such truth (a real talk show) gets no gesture-event scores.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import torch
from torch import Tensor

from models.events import (
    DetectorConfig,
    EventDetector,
    MatchCounts,
    detect,
    heat_maps,
    masked_bce,
    match,
    probabilities,
)
from models.fgd import windows_as_frames
from storage_schemas import io, layout
from storage_schemas.core.errors import ConfigError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, FRAME_DIM, FRAMES_PER_STEP, MAX_STEPS
from storage_schemas.core.vocab import SPLITS
from tasks.core.caching import canonical, code_version
from tasks.learning.determinism import deterministic, seeded_global_rng
from tasks.learning.sample_sets import SampleSet

log = logging.getLogger(__name__)

TRUTH_FILE = layout.SYNTH_TRUTH_FILE  # the Synth Show's episode truth (tasks/sources/synth_show)
# Postures held for a turn or a question, not moments: no time to be right about.
POSTURE_RULES = frozenset({"lean_in", "attend_lean"})
ALL_RULES = "all"  # the row of every rule together
DETECTOR_WEIGHTS = "detector.pt"
DETECTOR_RECORD = "detector.json"

WindowEvents = list[tuple[str, int]]  # (rule, frame in the window)


@dataclass(frozen=True)
class EventConfig:
    """How the event detector is trained and its detections are paired with the truth."""

    epochs: int = 60
    batch_size: int = 32
    learning_rate: float = 2e-3
    channels: int = 64
    sigma_frames: float = 2.0  # sd of a training heat map's bump
    tolerance_s: float = 0.4  # a detection this close to a true event of its rule is a hit
    min_gap_s: float = 0.4  # two detections of one rule at least this far apart
    min_train_events: int = 5  # a rule with fewer training events is not detected
    seed: int = 0
    num_threads: int = 1

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "channels", "num_threads", "min_train_events"):
            if getattr(self, name) < 1:
                raise ConfigError(f"EventConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("learning_rate", "sigma_frames", "tolerance_s", "min_gap_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"EventConfig.{name} must be > 0, got {getattr(self, name)}")

    @property
    def tolerance_frames(self) -> int:
        return int(round(self.tolerance_s * FPS))

    @property
    def min_gap_frames(self) -> int:
        return max(1, int(round(self.min_gap_s * FPS)))


# --------------------------------------------------------------------------------------------
# The truth


def video_events(settings: Settings, show: str, video_id: str) -> list[dict] | None:
    """The events of one episode's truth.json, or None when the video has none."""
    path = Path(layout.synth_dir(settings, show)) / video_id / TRUTH_FILE
    if not path.exists():
        return None
    return list(json.loads(path.read_text()).get("events", []))


def window_events(settings: Settings, show: str, kind: str, method: str, version: int | None,
                  samples: SampleSet) -> list[WindowEvents] | None:
    """Per sample (in `samples` order) its target person's events: (rule, frame). None when a
    video of the samples has no recorded truth."""
    rows = (io.scan("samples", settings, version=version)
            .filter((pl.col("show") == show) & (pl.col("kind") == kind)
                    & (pl.col("method") == method)
                    & pl.col("sample_id").is_in(list(samples.sample_ids)))
            .select("sample_id", "video_id", "start_s", "target_role", "n_steps").collect())
    by_id = {r["sample_id"]: r for r in rows.iter_rows(named=True)}
    events: dict[str, list[dict] | None] = {}
    out: list[WindowEvents] = []
    for sample_id in samples.sample_ids:
        row = by_id[sample_id]
        video = row["video_id"]
        if video not in events:
            events[video] = video_events(settings, show, video)
        if events[video] is None:
            return None
        n_frames = row["n_steps"] * FRAMES_PER_STEP
        window: WindowEvents = []
        for event in events[video]:
            if event["role"] != row["target_role"] or event["rule"] in POSTURE_RULES:
                continue
            frame = int(round(((event["start_s"] + event["end_s"]) / 2 - row["start_s"]) * FPS))
            if 0 <= frame < n_frames:
                window.append((event["rule"], frame))
        out.append(sorted(window, key=lambda e: (e[1], e[0])))
    return out


# --------------------------------------------------------------------------------------------
# The detector


@dataclass(frozen=True)
class FittedDetector:
    model: EventDetector
    rules: tuple[str, ...]  # kind index -> rule
    threshold: float  # best F1 on the validation truth
    train_events: int
    val_f1: float
    history: tuple[float, ...]  # per-epoch training loss
    key: str = ""  # detector_key: which training split and config fitted it


def _indexed(events: Sequence[WindowEvents], rules: Sequence[str]) -> list[list[tuple[int, int]]]:
    index = {rule: i for i, rule in enumerate(rules)}
    return [[(index[r], f) for r, f in window if r in index] for window in events]


def _frames(samples: SampleSet) -> tuple[Tensor, Tensor]:
    return windows_as_frames(samples.target_steps, samples.step_mask, FRAME_DIM)


def _counts(probs: np.ndarray, n_valid: Sequence[int], true: Sequence[Sequence[tuple[int, int]]],
            n_kinds: int, threshold: float, config: EventConfig) -> MatchCounts:
    total = MatchCounts.zeros(n_kinds)
    for b, valid in enumerate(n_valid):
        found = detect(probs[b], valid, threshold, config.min_gap_frames)
        total.add(match(true[b], found, n_kinds, config.tolerance_frames))
    return total


def _f1(counts: MatchCounts) -> float:
    paired, true, found = counts.paired.sum(), counts.true.sum(), counts.found.sum()
    return float(2 * paired / (true + found)) if true + found else 0.0


def fit_detector(train: SampleSet, train_events: Sequence[WindowEvents], val: SampleSet,
                 val_events: Sequence[WindowEvents],
                 config: EventConfig = EventConfig()) -> FittedDetector:
    """Train the detector on true training motion; pick its threshold on the validation truth."""
    counted: dict[str, int] = {}
    for window in train_events:
        for rule, _ in window:
            counted[rule] = counted.get(rule, 0) + 1
    rules = tuple(sorted(r for r, n in counted.items() if n >= config.min_train_events))
    if not rules:
        raise ConfigError(f"gesture events: no rule has {config.min_train_events} training "
                          "events: nothing to detect")
    n_frames = MAX_STEPS * FRAMES_PER_STEP
    frames, frame_mask = _frames(train)
    targets = heat_maps(_indexed(train_events, rules), n_frames, len(rules), config.sigma_frames)
    history = []
    with deterministic(config.num_threads):
        with seeded_global_rng(config.seed):
            model = EventDetector(DetectorConfig(FRAME_DIM, len(rules), config.channels))
        optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
        generator = torch.Generator().manual_seed(config.seed)
        for _ in range(config.epochs):
            model.train()
            total = 0.0
            for index in torch.randperm(len(frames), generator=generator).split(
                    config.batch_size):
                loss = masked_bce(model(frames[index]), targets[index], frame_mask[index])
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                total += float(loss.detach()) * len(index)
            history.append(total / len(frames))
        val_frames, val_mask = _frames(val)
        probs = probabilities(model, val_frames)
    n_valid = val_mask.sum(1).tolist()
    val_true = _indexed(val_events, rules)
    best = max((_f1(_counts(probs, n_valid, val_true, len(rules), t, config)), -t)
               for t in np.arange(0.1, 0.91, 0.05).round(2).tolist())
    return FittedDetector(model.eval(), rules, -best[1], sum(counted[r] for r in rules),
                          best[0], tuple(history))


def detector_key(train: SampleSet, train_events: Sequence[WindowEvents], val: SampleSet,
                 val_events: Sequence[WindowEvents], config: EventConfig) -> str:
    """Content hash of the true motion and events it is fitted and tuned on, the config and
    this code (its import closure: models.events)."""
    digest = hashlib.sha256()
    for samples, events in ((train, train_events), (val, val_events)):
        digest.update(samples.target_steps.contiguous().numpy().tobytes())
        digest.update(samples.step_mask.contiguous().numpy().tobytes())
        digest.update(json.dumps(list(events)).encode())
    digest.update(json.dumps(canonical(config), sort_keys=True).encode())
    digest.update(code_version(__name__).encode())
    return digest.hexdigest()[:16]


def load_or_fit_detector(settings: Settings, train: SampleSet,
                         train_events: Sequence[WindowEvents], val: SampleSet,
                         val_events: Sequence[WindowEvents],
                         config: EventConfig = EventConfig()) -> FittedDetector:
    """The cached detector of this training split (`<data root>/models/events/<key>/`), or a
    fresh fit, cached: every variant trained on one split is judged by the same detector."""
    key = detector_key(train, train_events, val, val_events, config)
    folder = Path(layout.models_dir(settings, layout.EVENTS_DIR, key))
    weights, record_path = folder / DETECTOR_WEIGHTS, folder / DETECTOR_RECORD
    if weights.exists() and record_path.exists():
        record = json.loads(record_path.read_text())
        model = EventDetector(DetectorConfig(FRAME_DIM, len(record["rules"]), config.channels))
        model.load_state_dict(torch.load(weights, weights_only=True))
        return FittedDetector(model.eval(), tuple(record["rules"]), record["threshold"],
                              record["train_events"], record["val_f1"],
                              tuple(record["history"]), key)
    detector = dataclasses.replace(fit_detector(train, train_events, val, val_events, config),
                                   key=key)
    folder.mkdir(parents=True, exist_ok=True)
    temp = folder / f"{layout.TEMP_PREFIX}{DETECTOR_WEIGHTS}"
    torch.save(detector.model.state_dict(), temp)
    os.replace(temp, weights)
    record = {"rules": list(detector.rules), "threshold": detector.threshold,
              "train_events": detector.train_events, "val_f1": detector.val_f1,
              "history": list(detector.history), "config": canonical(config)}
    temp = folder / f"{layout.TEMP_PREFIX}{DETECTOR_RECORD}"
    temp.write_text(json.dumps(record, indent=1))
    os.replace(temp, record_path)
    log.info("event detector %s: rules %s, threshold %.2f, validation F1 %.3f", key,
             ",".join(detector.rules), detector.threshold, detector.val_f1)
    return detector


# --------------------------------------------------------------------------------------------
# Scores


@dataclass(frozen=True)
class RuleScores:
    true: int
    found: int
    paired: int
    recall: float  # NaN without true events
    precision: float  # NaN without detections
    timing_s: float  # mean |time difference| of the pairs, NaN without pairs


@dataclass(frozen=True)
class EventScores:
    """Gesture-event scores of one predictor: per rule and over all rules (`ALL_RULES`)."""

    rules: dict[str, RuleScores] = field(default_factory=dict)

    @property
    def overall(self) -> RuleScores:
        return self.rules[ALL_RULES]

    def as_dict(self) -> dict[str, float]:
        """The MLflow metrics (without the `test_` prefix)."""
        o = self.overall
        return {"event_recall": o.recall, "event_precision": o.precision,
                "event_timing_s": o.timing_s}


def _rule_scores(true: int, found: int, paired: int, error_frames: float) -> RuleScores:
    return RuleScores(int(true), int(found), int(paired),
                      paired / true if true else math.nan,
                      paired / found if found else math.nan,
                      error_frames / paired / FPS if paired else math.nan)


def event_scores(detector: FittedDetector, steps: Tensor, samples: SampleSet,
                 events: Sequence[WindowEvents], config: EventConfig,
                 threshold: float | None = None) -> EventScores:
    """Detect events in windows `steps` (N, T, S) (masked by `samples.step_mask`) and pair them
    with the true `events` of `samples`. `threshold`: the detector's own (None) or another,
    as a diagnostic (does a lower one find gestures made too faintly?)."""
    frames, frame_mask = windows_as_frames(steps.float(), samples.step_mask, FRAME_DIM)
    with deterministic(config.num_threads):
        probs = probabilities(detector.model, frames)
    counts = _counts(probs, frame_mask.sum(1).tolist(), _indexed(events, detector.rules),
                     len(detector.rules),
                     detector.threshold if threshold is None else threshold, config)
    rules = {rule: _rule_scores(counts.true[k], counts.found[k], counts.paired[k],
                                counts.error_frames[k])
             for k, rule in enumerate(detector.rules)}
    rules[ALL_RULES] = _rule_scores(counts.true.sum(), counts.found.sum(), counts.paired.sum(),
                                    counts.error_frames.sum())
    return EventScores(rules)


def score_all(detector: FittedDetector, predictions: Mapping[str, Tensor], test: SampleSet,
              events: Sequence[WindowEvents], config: EventConfig) -> dict[str, EventScores]:
    """Event scores of every predictor's test windows."""
    return {name: event_scores(detector, steps, test, events, config)
            for name, steps in predictions.items()}


def event_rows(scores: Mapping[str, EventScores], labels: Mapping[str, str]
               ) -> list[dict[str, Any]]:
    """One row per predictor and rule (all rules first): true/detected/paired events, recall,
    precision and timing error."""
    return [{"predictor": labels.get(name, name), "rule": rule, "true": r.true,
             "detected": r.found, "paired": r.paired, "recall": r.recall,
             "precision": r.precision, "timing_s": r.timing_s}
            for name, s in scores.items()
            for rule, r in sorted(s.rules.items(), key=lambda kv: (kv[0] != ALL_RULES, kv[0]))]


@dataclass(frozen=True)
class EventEvaluation:
    """The gesture-event scores of one test set and the detector that measured them."""

    scores: dict[str, EventScores]  # predictor -> scores (the truth's: the detector's ceiling)
    rules: tuple[str, ...]
    threshold: float
    val_f1: float
    train_events: int
    key: str = ""  # the detector's cache key (a champion gate compares recalls of one key)

    def params(self) -> dict[str, str]:
        """What to log with the scores (MLflow params)."""
        return {"event_detector_rules": ",".join(self.rules),
                "event_detector_threshold": f"{self.threshold:.2f}",
                "event_detector_val_f1": f"{self.val_f1:.4f}",
                "event_detector_train_events": str(self.train_events),
                "event_detector_key": self.key}


def evaluate_events(settings: Settings, show: str, kind: str, method: str,
                    version: int | None, splits: Mapping[str, SampleSet],
                    predictions: Mapping[str, Tensor],
                    config: EventConfig = EventConfig()) -> EventEvaluation | None:
    """Fit the detector on the training split's truth and score every predictor's test windows
    (`predictions`: predictor -> (N_test, T, S)); None when the show records no events."""
    events = {}
    for split in SPLITS:
        events[split] = window_events(settings, show, kind, method, version, splits[split])
        if events[split] is None:
            log.info("%s/%s: no gesture-event truth for the %s split: no event scores",
                     show, kind, split)
            return None
    detector = load_or_fit_detector(settings, splits["train"], events["train"], splits["val"],
                                    events["val"], config)
    scores = score_all(detector, predictions, splits["test"], events["test"], config)
    return EventEvaluation(scores, detector.rules, detector.threshold, detector.val_f1,
                           detector.train_events, detector.key)
