"""One live conversation (the paper's future work, VI-A made real time): events in, motion out.

Time is a grid of 0.4 s steps (10 frames at 25 fps, one word per step as in paper V), counted
in seconds from the session's start. The client sends timed events as they happen:

* ``{"type": "word", "who": "robot" | "human", "word": "hello", "start_s": 1.2}`` (optional
  ``end_s``): a word the robot is about to say, or one the human said;
* ``{"type": "keypoints", "t_s": 1.24, "keypoints": [[x, y, z] x 12]}``: the human's 12 keypoints
  in the paper's frame (IV-D), e.g. from a webcam through the project's MediaPipe estimator;
* ``{"type": "end"}``: the conversation is over.

and receives every step ``lead_steps`` ahead of its playback time. A step is **speaking** when
the robot has a word for it (the speaking model, one step per word, the turn's words in windows
of 7), otherwise **listening** (the listening model over the human's words and motion of the
current 70-frame window; a window without words is valid, listeners react to pauses too). Steps
are produced once each, in order; the first step of a robot turn is produced as soon as its
first word arrives, not at the next tick.

Each step holds the 10 frames of 12 keypoints (avatar bone lengths) and one Pepper key frame
(paper VI-A: one frame in ten) retargeted within Pepper's limits and rate-limited to
`speed_fraction` of each joint's URDF velocity from the previous key, so a turn change (or any
jump) never asks the robot to move faster than it can. Where a new window or a turn change
restarts the model, the first `blend_frames` frames blend from the previous step's last pose.

Future motion of the human is unknown when a step is produced ahead of time: the speaker's steps
fed to the listening model hold the last keypoints received (a still neutral speaker when none
were sent).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.skeleton import FPS, FRAME_DIM, FRAMES_PER_STEP, MAX_STEPS, N_KEYPOINTS
from storage_schemas.core.vocab import LISTENING, SPEAKING
from tasks.gesture.normalize import vectors_to_coordinates
from tasks.gesture.packing import pack_steps
from tasks.learning.samples import words_in_window
from tasks.learning.served_model import (
    EncoderCache,
    MotionGenerator,
    StepRequest,
    keypoints_to_features,
    text_words,
)
from tasks.pepper import JOINT_NAMES, NEUTRAL_POSE, PEPPER_LIMITS, TimelineConfig, retarget

STEP_S = FRAMES_PER_STEP / FPS  # 0.4 s
ROBOT, HUMAN = "robot", "human"
SPEAKERS = (ROBOT, HUMAN)


class ProtocolError(GesturebotError):
    """A client event the session cannot use; the message says why and what to send instead."""


@dataclass(frozen=True)
class SessionConfig:
    """Limits and behaviour of one session."""

    lead_steps: int = 1  # steps produced ahead of their playback time
    blend_frames: int = 5  # frames blended from the previous pose where the model restarts
    keys_per_step: int = 1  # Pepper key frames per 10-frame step (paper VI-A: 1)
    speed_fraction: float = TimelineConfig().speed_fraction  # of the URDF velocity, per joint
    max_pending_words: int = 64  # robot words waiting for their step
    max_word_chars: int = 40
    max_event_lag_s: float = 30.0  # events may not be older than this behind the step grid
    max_future_s: float = 60.0  # nor further ahead of the session clock

    def __post_init__(self) -> None:
        if self.lead_steps < 0 or not 0 <= self.blend_frames <= FRAMES_PER_STEP:
            raise ValueError("SessionConfig: lead_steps >= 0 and 0 <= blend_frames <= 10")
        if FRAMES_PER_STEP % self.keys_per_step:
            raise ValueError("SessionConfig.keys_per_step must divide 10")


@dataclass(frozen=True)
class Word:
    who: str
    text: str
    start_s: float
    end_s: float

    @property
    def midpoint_s(self) -> float:
        return (self.start_s + self.end_s) / 2


@dataclass(frozen=True)
class Step:
    """10 frames of motion from `t0_s` and Pepper's key frame(s) for them."""

    index: int
    t0_s: float
    mode: str  # speaking | listening
    keypoints: np.ndarray  # (10, 12, 3) metres, belly at the origin, paper frame
    key_times_s: np.ndarray  # (K,) session time of each Pepper key
    key_angles: np.ndarray  # (K, J) rad, JOINT_NAMES order, within limits
    words: tuple[str, ...]  # the words this step's model call saw (speaking: ends with its own)
    compute_ms: float  # this step's share of the compute of the batch that made it
    batch_ms: float = 0.0  # wall time of that batch (what the step waited for)
    batch_steps: int = 1  # steps in that batch (all sessions)

    def to_message(self, dropped: int = 0, skipped: int = 0) -> dict[str, Any]:
        return {
            "type": "motion", "step": self.index, "t0_s": round(self.t0_s, 4), "fps": FPS,
            "mode": self.mode, "words": list(self.words),
            "keypoints": np.round(self.keypoints, 4).tolist(),
            "pepper": {"times_s": np.round(self.key_times_s, 4).tolist(),
                       "angles": np.round(self.key_angles, 5).tolist()},
            "compute_ms": round(self.compute_ms, 3), "batch_ms": round(self.batch_ms, 3),
            "batch_steps": self.batch_steps, "dropped": dropped, "skipped": skipped,
        }


def _number(event: dict[str, Any], name: str, required: bool = True) -> float | None:
    value = event.get(name)
    if value is None and not required:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ProtocolError(f"{event.get('type')} event: {name!r} must be a finite number of "
                            f"seconds, got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class StepPlan:
    """A step decided but not yet computed: its model request and whether the model restarts
    there (a new window or a turn change: the first frames blend from the previous pose)."""

    index: int
    mode: str  # speaking | listening
    words: tuple[str, ...]
    request: StepRequest
    restart: bool


@dataclass
class _Window:
    """The model window being filled: its first step and, for speaking, its words so far."""

    mode: str
    first_step: int
    words: list[str] = field(default_factory=list)
    continues_at: int = 0  # speaking: the step whose word joins this window (one per word)
    cache: EncoderCache = field(default_factory=EncoderCache)  # its encoder states so far


class Session:
    """One conversation: `accept` events, `due` steps by the clock. Not thread-safe."""

    def __init__(self, speaking: MotionGenerator, listening: MotionGenerator,
                 config: SessionConfig | None = None) -> None:
        if speaking.kind != SPEAKING or listening.kind != LISTENING:
            raise ValueError("Session needs a speaking and a listening model")
        if speaking.card.method != listening.card.method:
            raise ValueError("the speaking and listening models use different normalisations")
        self.speaking, self.listening = speaking, listening
        self.config = config or SessionConfig()
        self.next_step = 0
        self.skipped = 0  # steps not made because their playback was over (plan(skip_late))
        self.robot_words: deque[Word] = deque()
        self.human_words: list[Word] = []
        self._last_start = dict.fromkeys(SPEAKERS, -math.inf)
        self._human_frames: dict[int, np.ndarray] = {}  # frame index -> (36,) features
        self._pending_frames: dict[int, np.ndarray] = {}  # frame index -> (12, 3) keypoints
        self._last_keypoint_t = -math.inf
        self._neutral = self._neutral_features()
        self._window: _Window | None = None
        self._blend_next = False  # steps were skipped: the next one blends from the last pose
        self._last_vectors: np.ndarray | None = None  # (12, 3) last frame produced
        self._pose = dict(NEUTRAL_POSE)
        self._last_key_t = 0.0
        self.ended = False

    # --- events ------------------------------------------------------------------------------

    def accept(self, event: Any, now_s: float) -> None:
        """Validate and take one client event (a parsed JSON object); ProtocolError if bad."""
        if not isinstance(event, dict):
            raise ProtocolError(f"an event is a JSON object with a 'type', got "
                                f"{type(event).__name__}")
        kind = event.get("type")
        if self.ended:
            raise ProtocolError("the session has ended: open a new one")
        if kind == "word":
            self._accept_word(event, now_s)
        elif kind == "keypoints":
            self._accept_keypoints(event, now_s)
        elif kind == "end":
            self.ended = True
        else:
            raise ProtocolError(f"unknown event type {kind!r}: send 'word', 'keypoints' or 'end'")

    def _check_time(self, what: str, t: float, now_s: float) -> None:
        if t < 0:
            raise ProtocolError(f"{what}: time {t} s is before the session started (times are "
                                "seconds from the 'ready' message)")
        if t > now_s + self.config.max_future_s:
            raise ProtocolError(f"{what}: time {t:.2f} s is more than "
                                f"{self.config.max_future_s:.0f} s ahead of the session clock "
                                f"({now_s:.2f} s)")

    def _accept_word(self, event: dict[str, Any], now_s: float) -> None:
        who, text = event.get("who"), event.get("word")
        if who not in SPEAKERS:
            raise ProtocolError(f"word event: 'who' must be one of {SPEAKERS}, got {who!r}")
        if not isinstance(text, str) or not text.strip():
            raise ProtocolError(f"word event: 'word' must be a non-empty string, got {text!r}")
        if len(text) > self.config.max_word_chars:
            raise ProtocolError(f"word event: a word of {len(text)} characters is longer than "
                                f"{self.config.max_word_chars}: send one word per event")
        tokens = text_words(text)
        if len(tokens) != 1:
            raise ProtocolError(f"word event: {text!r} is not one word: send one word per event")
        start = _number(event, "start_s")
        end = _number(event, "end_s", required=False)
        assert start is not None
        self._check_time("word event", start, now_s)
        if end is None:
            end = start + STEP_S
        if end < start:
            raise ProtocolError(f"word event: end_s {end} is before start_s {start}")
        if start < self._last_start[who]:
            raise ProtocolError(f"word event out of order: {who} word {text!r} starts at "
                                f"{start} s, before that speaker's previous word "
                                f"({self._last_start[who]} s); send words in spoken order")
        word = Word(who, tokens[0], start, end)
        if who == ROBOT:
            if len(self.robot_words) >= self.config.max_pending_words:
                raise ProtocolError(f"too many robot words ahead ({len(self.robot_words)} wait "
                                    "for their step): send them closer to when they are said")
            self.robot_words.append(word)
        else:
            if start < self.next_step * STEP_S - self.config.max_event_lag_s:
                raise ProtocolError(f"word event: {start} s is too old for this session")
            self.human_words.append(word)
        self._last_start[who] = start

    def _accept_keypoints(self, event: dict[str, Any], now_s: float) -> None:
        t = _number(event, "t_s")
        assert t is not None
        self._check_time("keypoints event", t, now_s)
        if t <= self._last_keypoint_t:
            raise ProtocolError(f"keypoints event out of order: t_s {t} is not after the "
                                f"previous one ({self._last_keypoint_t})")
        try:
            k = np.asarray(event.get("keypoints"), dtype=np.float64)
        except (TypeError, ValueError):
            raise ProtocolError("keypoints event: 'keypoints' must be 12 [x, y, z] "
                                "triples") from None
        if k.shape != (N_KEYPOINTS, 3) or not np.isfinite(k).all():
            raise ProtocolError(f"keypoints event: 'keypoints' must be 12 finite [x, y, z] "
                                f"triples (paper frame, metres), got shape {k.shape}")
        self._last_keypoint_t = t
        # normalised in one batch when a step needs them (cheaper than one call per frame)
        self._pending_frames[int(round(t * FPS))] = k
        if len(self._pending_frames) > self.config.max_event_lag_s * FPS:
            self._normalize_pending()

    def _normalize_pending(self) -> None:
        if self._pending_frames:
            frames = sorted(self._pending_frames)
            features = keypoints_to_features(np.stack([self._pending_frames[f] for f in frames]),
                                             self.listening.card.method,
                                             self.listening.card.stats)
            self._human_frames.update(zip(frames, features, strict=True))
            self._pending_frames.clear()
        oldest = int((self.next_step * STEP_S - self.config.max_event_lag_s) * FPS)
        for stale in [f for f in self._human_frames if f < oldest]:
            del self._human_frames[stale]

    # --- steps -------------------------------------------------------------------------------
    #
    # A step is made in two parts so that a service can batch the model calls of many
    # sessions: `plan` (the window bookkeeping and the model's inputs, in grid order) and
    # `finish` (blending, Pepper retargeting and rate limits, in the same order). `due` does
    # both for this session alone.

    @property
    def urgent(self) -> bool:
        """A robot turn's first word has arrived: its step should be made now, not next tick."""
        return self._robot_word_for(self.next_step) is not None and (
            self._window is None or self._window.mode != SPEAKING)

    def due(self, now_s: float) -> list[Step]:
        """Every step whose start is within `lead_steps` of `now_s`, plus the first step of a
        robot turn whose word has arrived (first motion without waiting for the tick)."""
        plans = self.plan(now_s)
        steps = []
        for plan in plans:
            started = time.perf_counter()
            generator = self.speaking if plan.mode == SPEAKING else self.listening
            features = generator.last_steps([plan.request])[0]
            steps.append(self.finish(plan, features, started))
        return steps

    def plan(self, now_s: float, ahead_s: float = 0.0, skip_late: bool = False
             ) -> list[StepPlan]:
        """The steps now due (their start within `lead_steps` + `ahead_s` of `now_s`, plus a
        robot turn's first step), in order; the caller computes each plan's model request
        and hands the result to `finish` in the same order.

        With `skip_late`, steps whose playback is already over are not made (counted in
        `skipped`, with the robot words they would have said): a service that fell behind
        catches up with the present instead of spending its time on motion no one can play.
        """
        if skip_late:
            self._skip_late(now_s)
        horizon = now_s + self.config.lead_steps * STEP_S + ahead_s
        plans = []
        while self.next_step * STEP_S <= horizon + 1e-9:
            plans.append(self._plan_next())
        if self.urgent:
            plans.append(self._plan_next())
        return plans

    def _skip_late(self, now_s: float) -> None:
        """Skip the steps whose playback is over, keeping the windows they belong to: a
        skipped step's robot word stays in its speaking window (the next step's model sees the
        whole turn so far, as if no step had been skipped), and a skipped step without a word
        does not end the robot's turn (its word may only arrive late). The next step made
        blends from the last pose played."""
        playing = int(now_s // STEP_S)  # the step being played now
        if self.next_step >= playing:
            return
        self.skipped += playing - self.next_step
        for index in range(self.next_step, playing):
            word = self._robot_word_for(index)
            window = self._window
            if word is not None:
                self.robot_words.popleft()
                self._speaking_window(index, word)
            elif window is not None and window.mode == SPEAKING:
                window.continues_at = index + 1
            else:
                self._listening_window(index)
        self.next_step = playing
        self._blend_next = True

    def _robot_word_for(self, step: int) -> Word | None:
        """The next robot word, if it is said by the end of `step`."""
        if self.robot_words and self.robot_words[0].start_s < (step + 1) * STEP_S:
            return self.robot_words[0]
        return None

    def produce(self) -> Step:
        """The next step of the grid (speaking if the robot has a word for it)."""
        started = time.perf_counter()
        plan = self._plan_next()
        generator = self.speaking if plan.mode == SPEAKING else self.listening
        return self.finish(plan, generator.last_steps([plan.request])[0], started)

    def _plan_next(self) -> StepPlan:
        index = self.next_step
        word = self._robot_word_for(index)
        if word is not None:
            self.robot_words.popleft()
            plan = self._speaking_step(index, word)
        else:
            plan = self._listening_step(index)
        self.next_step += 1
        return plan

    def finish(self, plan: StepPlan, features: np.ndarray, started: float | None = None,
               compute_ms: float | None = None) -> Step:
        """The step of `plan` from its model output `features` (360,) or (10, 36): body
        vectors, blend where the model restarted, and Pepper's keys. Plans of one session
        must be finished in the order they were planned."""
        generator = self.speaking if plan.mode == SPEAKING else self.listening
        vectors = generator.vectors(np.asarray(features).reshape(FRAMES_PER_STEP, FRAME_DIM))
        vectors = self._blend(vectors) if plan.restart else vectors  # (10, 12, 3)
        self._last_vectors = vectors[-1]
        keys = np.arange(FRAMES_PER_STEP // self.config.keys_per_step - 1, FRAMES_PER_STEP,
                         FRAMES_PER_STEP // self.config.keys_per_step)
        key_times = plan.index * STEP_S + (keys + 1) / FPS
        key_angles = self._pepper_keys(vectors[keys], key_times)
        if compute_ms is None:
            compute_ms = 0.0 if started is None else (time.perf_counter() - started) * 1e3
        return Step(plan.index, plan.index * STEP_S, plan.mode, vectors_to_coordinates(vectors),
                    key_times, key_angles, plan.words, compute_ms, compute_ms)

    def _speaking_step(self, index: int, word: Word) -> StepPlan:
        window, restart = self._speaking_window(index, word)
        words = tuple(window.words)
        return StepPlan(index, SPEAKING, words,
                        StepRequest(words, len(words), cache=window.cache),
                        restart or self._take_blend())

    def _speaking_window(self, index: int, word: Word) -> tuple[_Window, bool]:
        """The speaking window that takes `word` at step `index` (a new one after listening,
        after a full window or after a gap in the turn) and whether the model restarts."""
        window = self._window
        restart = window is None or window.mode != SPEAKING or len(window.words) >= MAX_STEPS \
            or index != window.continues_at
        if restart or window is None:
            window = self._window = _Window(SPEAKING, index)
        window.words.append(word.text)
        window.continues_at = index + 1
        return window, restart

    def _listening_window(self, index: int) -> tuple[_Window, bool]:
        """The listening window that holds step `index` and whether the model restarts."""
        window = self._window
        restart = window is None or window.mode != LISTENING or \
            index >= window.first_step + MAX_STEPS
        if restart or window is None:
            window = self._window = _Window(LISTENING, index)
        return window, restart

    def _take_blend(self) -> bool:
        blend, self._blend_next = self._blend_next, False
        return blend

    def _listening_step(self, index: int) -> StepPlan:
        window, restart = self._listening_window(index)
        first = window.first_step
        n_steps = index - first + 1
        frames = self._speaker_frames(first * FRAMES_PER_STEP, n_steps * FRAMES_PER_STEP)
        steps, step_mask = pack_steps(frames)
        human = [w for w in self.human_words if w.midpoint_s >= first * STEP_S]
        chosen = words_in_window(np.array([w.midpoint_s for w in human]), first * FRAMES_PER_STEP,
                                 n_steps)[:MAX_STEPS]
        words = tuple(human[i].text for i in chosen)
        self.human_words = [w for w in self.human_words if w.end_s >= first * STEP_S - 1.0]
        return StepPlan(index, LISTENING, words,
                        StepRequest(words, n_steps, steps, step_mask, window.cache),
                        restart or self._take_blend())

    def _speaker_frames(self, first_frame: int, n_frames: int) -> np.ndarray:
        """(n, 36) the human's features; frames not received hold the previous one."""
        self._normalize_pending()
        out = np.empty((n_frames, FRAME_DIM), dtype=np.float32)
        known = sorted(f for f in self._human_frames if f < first_frame + n_frames)
        before = [f for f in known if f < first_frame]
        last = self._human_frames[before[-1]] if before else self._neutral
        for i in range(n_frames):
            last = self._human_frames.get(first_frame + i, last)
            out[i] = last
        return out

    def _neutral_features(self) -> np.ndarray:
        rest = np.zeros((N_KEYPOINTS, 3))
        rest[1:, 2] = 1.0  # an upright, still body
        k = vectors_to_coordinates(rest)[None]
        return keypoints_to_features(k, self.listening.card.method, self.listening.card.stats)[0]

    def _blend(self, vectors: np.ndarray) -> np.ndarray:
        n = self.config.blend_frames
        if self._last_vectors is None or n == 0:
            return vectors
        out = vectors.copy()
        for i in range(n):
            a = (i + 1) / (n + 1)
            mixed = (1 - a) * self._last_vectors + a * vectors[i]
            norms = np.linalg.norm(mixed, axis=-1, keepdims=True)
            out[i] = np.where(norms > 1e-9, mixed / np.maximum(norms, 1e-9), 0.0)
        return out

    def _pepper_keys(self, vectors: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Retarget the key frames from the last pose; clamp and rate-limit every joint."""
        angles = retarget(vectors, previous=self._pose, deviation=False).angles  # (K, J)
        previous_t = self._last_key_t
        for k in range(angles.shape[0]):
            dt = float(times[k] - previous_t)
            for j, name in enumerate(JOINT_NAMES):
                limit = PEPPER_LIMITS[name]
                budget = limit.velocity * self.config.speed_fraction * dt * (1 - 1e-9)
                last = self._pose[name]
                value = min(max(angles[k, j], last - budget), last + budget)
                angles[k, j] = min(max(value, limit.lower), limit.upper)
                self._pose[name] = float(angles[k, j])
            previous_t = float(times[k])
        self._last_key_t = previous_t
        return angles
