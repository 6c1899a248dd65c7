"""The served gesture model: text (+ the speaker's motion) -> body motion + a Pepper timeline.

A registered listening or speaking model (tasks/learning/registry.py) is an MLflow **pyfunc**
model that carries everything it needs as artifacts, so that
``mlflow.pyfunc.load_model("models:/gesturebot-speaking@champion").predict(...)`` and
``mlflow models serve`` work without the data root it was trained from:

* ``network``: the seq2seq network's weights and sizes (paper V; models/seq2seq.py);
* ``vocabulary``: the 360-D word vectors it was trained with (paper V) and the out-of-vocabulary
  vector, as plain arrays (no gensim needed to serve);
* ``card``: what it was trained on (kind, normalisation method, show, word model, samples
  fingerprint) and, for global normalisation, the training split's statistics (paper IV-E).

Input, one row per request (a pandas DataFrame, or JSON ``dataframe_records``):

* ``text``: the words (speaking: what the robot says; listening: what the human says);
* ``speaker_keypoints`` (listening only): the speaker's 12 keypoints per frame at 25 fps,
  (T, 12, 3) in the paper's frame (IV-D: metres, z up, as `poses.keypoints_3d` stores them);
* ``word_starts_s`` (listening, optional): when each word starts; else one word per 0.4 s step.

Output, one dict per row: ``keypoints`` (T, 12, 3): the generated body with the avatar's bone
lengths, belly at the origin; ``pepper_timeline``: ALMotion.angleInterpolation arguments within
Pepper's limits (tasks/pepper/); ``words`` with times; ``fps``; ``n_frames``.

Speaking (paper V): one 10-frame step per word, 7 words per window. Listening: the speaker's
motion is rotated and normalised like the training data (IV-D, IV-E), cut into 70-frame windows,
and each window takes the words whose midpoint falls inside it (the samples stage's rule).
"""

from __future__ import annotations

import json
import logging
import re
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import mlflow
import mlflow.pyfunc
import numpy as np
import pandas as pd
import polars as pl
import torch
from torch import nn
from torch.nn import functional as F

from models.config import ROLE_COUNT
from models.seq2seq import ListeningModel, Seq2SeqConfig, SpeakingModel, build_model
from storage_schemas import files, io, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import (
    FPS,
    FRAME_DIM,
    FRAMES_PER_STEP,
    MAX_STEPS,
    N_KEYPOINTS,
    STEP_DIM,
    WORD_DIM,
)
from storage_schemas.core.vocab import GLOBAL, LISTENING, SPEAKING, VECTOR
from tasks.gesture.normalize import (
    GlobalStats,
    denormalize_global,
    normalize_frames,
    normalize_vector,
    vectors_to_coordinates,
)
from tasks.gesture.packing import pack_steps, unpack_steps
from tasks.learning.samples import words_in_window
from tasks.learning.word_vectors import load_word_lookup, read_word_model
from tasks.pepper import TimelineConfig, build_timeline, retarget

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
NETWORK, VOCABULARY, CARD = "network", "vocabulary", "card"
DRIVABLE_METHODS = (VECTOR, GLOBAL)
SECONDS_PER_STEP = FRAMES_PER_STEP / FPS  # 0.4 s: one step of 10 frames ~ one word (paper V)
WINDOW_FRAMES = MAX_STEPS * FRAMES_PER_STEP  # 70

_WORD = re.compile(r"[\w']+")


def text_words(text: str) -> list[str]:
    """Lower-case word tokens as the words table stores them ("Hello, you!" -> hello, you)."""
    return [w.strip("'") for w in _WORD.findall(text.lower()) if w.strip("'")]


# ---------------------------------------------------------------------------------------------
# Model features <-> body


def frames_to_vectors(frames: np.ndarray, method: str,
                      stats: GlobalStats | None = None) -> np.ndarray:
    """Model/table features (T, 36) of `method` -> unit vectors (T, 12, 3) from parents."""
    k = np.asarray(frames, dtype=np.float64).reshape(-1, N_KEYPOINTS, 3)
    if method == VECTOR:
        return k
    if method == GLOBAL:
        if stats is None:
            raise InputError("global-normalised motion needs its training statistics "
                             "(normalization_stats) to be turned back into a body")
        vectors, _ = normalize_vector(denormalize_global(k, stats))
        return vectors
    raise ConfigError(
        f"method {method!r} cannot drive a body: individual normalisation rescales each frame's "
        f"axes separately; use a model trained with one of {DRIVABLE_METHODS}"
    )


def keypoints_to_features(keypoints: np.ndarray, method: str,
                          stats: GlobalStats | None = None) -> np.ndarray:
    """(T, 12, 3) keypoints in the paper's frame -> (T, 36) model features (IV-D rotation + IV-E).

    Degenerate frames come back zeroed, as the normalisation stage stores them.
    """
    k = np.asarray(keypoints, dtype=np.float64)
    if k.ndim != 3 or k.shape[1:] != (N_KEYPOINTS, 3) or k.shape[0] == 0:
        raise InputError(f"speaker keypoints must be (T, 12, 3) with T >= 1 frames at 25 fps in "
                         f"the paper's frame, got shape {k.shape}")
    if method not in DRIVABLE_METHODS:
        raise ConfigError(f"method {method!r}: a served model uses one of {DRIVABLE_METHODS}")
    if method == GLOBAL and stats is None:
        raise InputError("a global-normalised model needs its training statistics")
    normalized = normalize_frames(k, method, stats)
    return normalized.features.reshape(-1, FRAME_DIM).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# What a served model carries


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """Word -> 360-D vector, with the out-of-vocabulary vector the model was trained with."""

    words: tuple[str, ...]
    vectors: np.ndarray  # (n, 360) float32
    oov_vector: np.ndarray  # (360,) float32

    def __post_init__(self) -> None:
        if self.vectors.shape != (len(self.words), WORD_DIM):
            raise InputError(f"vocabulary: {len(self.words)} words but vectors of shape "
                             f"{self.vectors.shape} (expected (n, {WORD_DIM}))")
        object.__setattr__(self, "_index", {w: i for i, w in enumerate(self.words)})

    @classmethod
    def from_lookup(cls, lookup: Any) -> Vocabulary:
        """From a tasks.learning.word_vectors.WordLookup (gensim KeyedVectors)."""
        kv = lookup.vectors
        return cls(tuple(kv.index_to_key), np.asarray(kv.vectors, np.float32),
                   np.asarray(lookup.oov_vector, np.float32))

    def embed(self, words: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """(vectors (n, 360) float32, oov (n,) bool) for `words` in order."""
        index = self._index  # type: ignore[attr-defined]
        out = np.empty((len(words), WORD_DIM), dtype=np.float32)
        oov = np.zeros(len(words), dtype=bool)
        for i, word in enumerate(words):
            j = index.get(word)
            if j is None:
                out[i], oov[i] = self.oov_vector, True
            else:
                out[i] = self.vectors[j]
        return out, oov

    def window(self, words: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """At most 7 words -> (7, 360) zero-padded vectors and (7,) mask (paper V)."""
        if len(words) > MAX_STEPS:
            raise InputError(f"a window holds at most {MAX_STEPS} words, got {len(words)}")
        vectors = np.zeros((MAX_STEPS, WORD_DIM), dtype=np.float32)
        mask = np.zeros(MAX_STEPS, dtype=bool)
        if words:
            vectors[: len(words)] = self.embed(list(words))[0]
            mask[: len(words)] = True
        return vectors, mask

    def save(self, path: Path) -> Path:
        np.savez(path, words=np.array(self.words, dtype=str), vectors=self.vectors,
                 oov_vector=self.oov_vector)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        with np.load(path, allow_pickle=False) as data:
            return cls(tuple(str(w) for w in data["words"]), data["vectors"].astype(np.float32),
                       data["oov_vector"].astype(np.float32))


@dataclass(frozen=True)
class ModelCard:
    """What a served model was trained on (logged as its `card` artifact and as tags)."""

    kind: str
    method: str
    show: str
    network: Seq2SeqConfig
    stats: GlobalStats | None = None  # the training split's, for global normalisation
    word_model_id: str = ""
    dataset_fingerprint: str = ""
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.method not in DRIVABLE_METHODS:
            raise ConfigError(f"model card: method {self.method!r} cannot drive a body; a "
                              f"served model uses one of {DRIVABLE_METHODS}")
        if self.method == GLOBAL and self.stats is None:
            raise ConfigError("model card: a global-normalised model needs its training stats")

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["stats"] = None if self.stats is None else asdict(self.stats)
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ModelCard:
        if data.get("format_version") != FORMAT_VERSION:
            raise InputError(f"served model format {data.get('format_version')!r}: this "
                             f"gesturebot reads format {FORMAT_VERSION}; re-register the model")
        stats = data.get("stats")
        return cls(**(data | {"network": Seq2SeqConfig(**data["network"]),
                              "stats": None if stats is None else GlobalStats(**stats)}))


# ---------------------------------------------------------------------------------------------
# Generation


@dataclass(frozen=True)
class GeneratedMotion:
    """One generated motion: model features, unit vectors and the words with their times."""

    features: np.ndarray  # (T, 36) in the model's normalisation
    vectors: np.ndarray  # (T, 12, 3) unit vectors from each keypoint's parent
    words: tuple[tuple[str, float, float], ...]  # (word, start_s, end_s)

    @property
    def keypoints(self) -> np.ndarray:
        """(T, 12, 3) coordinates with the avatar's bone lengths, belly at the origin."""
        return vectors_to_coordinates(self.vectors)


class EncoderCache:
    """The encoder states of one live window, so that its next step encodes only what is new.

    Step k of a window needs the encoders' state after its first k words (and k speaker
    steps, paper V); step k + 1 shares that prefix. A cache keeps, per encoder, the inputs it
    has read and the state after each of them; a request continues from the longest cached
    prefix that equals its own inputs (compared element by element, so an element that
    changed, such as a speaker step whose frames have arrived since, is read again).
    Exact by construction: the masked encoders' state after a prefix depends on the prefix
    only. One cache per window and model; not shared between sessions.
    """

    def __init__(self) -> None:
        self._owner: int | None = None  # id of the network whose states these are
        self._inputs: dict[str, np.ndarray] = {}  # encoder -> (k, D) inputs read
        self._states: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}  # (k, N, H) h, c

    def prefix(self, owner: int, encoder: str, inputs: np.ndarray) -> int:
        """How many leading elements of `inputs` (n, D) have a cached state."""
        if owner != self._owner:
            self._owner, self._inputs, self._states = owner, {}, {}
            return 0
        cached = self._inputs.get(encoder)
        if cached is None:
            return 0
        n = min(len(cached), len(inputs))
        same = (cached[:n] == inputs[:n]).all(axis=1)
        return n if same.all() else int(np.argmin(same))

    def state(self, encoder: str, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The (h, c) each (N, H) after the first k >= 1 cached elements."""
        h, c = self._states[encoder]
        return h[k - 1], c[k - 1]

    def store(self, encoder: str, inputs: np.ndarray, kept: int, h: torch.Tensor,
              c: torch.Tensor) -> None:
        """`inputs` (n, D) read: the first `kept` states were cached, `h`/`c` (n - kept, N, H)
        are the states after each later element."""
        if kept:
            old_h, old_c = self._states[encoder]
            h, c = torch.cat([old_h[:kept], h]), torch.cat([old_c[:kept], c])
        self._inputs[encoder] = np.array(inputs, copy=True)
        self._states[encoder] = (h, c)


@dataclass(frozen=True, eq=False)
class StepRequest:
    """One live step to compute: step `n_steps` of the window over `words` (<= 7) and, for
    the listening model, the speaker's (7, 360) steps and (7,) step mask (paper V).
    `cache`: the window's encoder states (the same object for every step of one window)."""

    words: tuple[str, ...]
    n_steps: int
    speaker_steps: np.ndarray | None = None
    step_mask: np.ndarray | None = None
    cache: EncoderCache | None = None


def _reads_whole_window(network: nn.Module) -> bool:
    """Variants whose decoder reads more than the encoders' final state: attention over every
    word, word timing (each step's words), word onsets (where each step's words start),
    prosody (each step's pitch and energy: unknown, zero, when served from text); the live
    fast paths do not cover them. (A role-input decoder reads a constant role, which
    they do cover.)"""
    config = network.config
    return any(getattr(config, name, False)
               for name in ("attention", "word_timing", "word_onsets", "prosody"))


def _served_role(network: nn.Module, rows: int) -> torch.Tensor | None:
    """(rows, ROLE_COUNT) the served role's one-hot input of a role-input decoder (role 0,
    the host: a served model makes the host's motion), else None."""
    if not getattr(network.config, "role_input", False):
        return None
    one_hot = torch.zeros(rows, ROLE_COUNT)
    one_hot[:, 0] = 1.0
    return one_hot


def _with_role(previous: torch.Tensor, role: torch.Tensor | None) -> torch.Tensor:
    return previous if role is None else torch.cat([previous, role[: previous.shape[0]]], 1)


class MotionGenerator:
    """A listening or speaking network with its vocabulary and card: words -> motion."""

    def __init__(self, network: nn.Module, vocabulary: Vocabulary, card: ModelCard) -> None:
        if getattr(network, "KIND", card.kind) != card.kind:
            raise ConfigError(f"a {network.KIND} network cannot serve as a {card.kind} model")
        self.network = network.eval()
        self.vocabulary = vocabulary
        self.card = card

    @property
    def kind(self) -> str:
        return self.card.kind

    def window(self, words: Sequence[str], speaker_steps: np.ndarray | None = None,
               step_mask: np.ndarray | None = None) -> np.ndarray:
        """One model window: <= 7 words [+ the speaker's (7, 360) steps] -> (7, 360) steps."""
        vectors, mask = self.vocabulary.window(words)
        return self.generate(vectors, mask, speaker_steps, step_mask)

    def first_steps(self, words: Sequence[str], n_steps: int,
                    speaker_steps: np.ndarray | None = None,
                    step_mask: np.ndarray | None = None) -> np.ndarray:
        """The first `n_steps` (n, 360) steps of `window(...)`, computing only those.

        What a live session needs: step k of a window is known once its first k words (and
        k speaker steps) are. The masked encoders' state only advances on valid elements, so
        encoding the valid prefix alone gives the same state, and the decoder's first n steps
        do not depend on its later ones: the result equals ``window(...)[:n_steps]``. Networks
        other than the paper's two classes, and variants that attend over every word of the
        window (`Seq2SeqConfig.attention`) or read the words of each step
        (`Seq2SeqConfig.word_timing`: word i in step i, one 0.4 s step per word), run the
        full window. A role-input decoder (`Seq2SeqConfig.role_input`) reads the host's role.
        """
        vectors, mask = self.vocabulary.window(words)
        network = self.network
        if type(network) not in (SpeakingModel, ListeningModel) or _reads_whole_window(network):
            return self.generate(vectors, mask, speaker_steps, step_mask)[:n_steps]
        n_words = int(mask.sum())
        with torch.inference_mode():
            config = network.config
            if n_words:
                w = torch.from_numpy(vectors[:n_words]).unsqueeze(0)  # (1, n_words, 360)
                h, c = network.text_encoder(w, torch.ones(1, n_words, dtype=torch.bool))
            else:  # no words: the encoder's zero state (it never advances on padding)
                h = torch.zeros(config.num_layers, 1, config.hidden_size)
                c = torch.zeros_like(h)
            if self.kind == LISTENING:
                if speaker_steps is None or step_mask is None:
                    raise InputError("the listening model needs the speaker's steps and mask")
                n_in = int(np.asarray(step_mask, bool).sum())
                if n_in:
                    s = torch.as_tensor(np.asarray(speaker_steps, np.float32).reshape(
                        MAX_STEPS, STEP_DIM)[:n_in]).unsqueeze(0)  # (1, n_in, 360)
                    h_k, c_k = network.keypoint_encoder(s, torch.ones(1, n_in,
                                                                      dtype=torch.bool))
                    h, c = h + h_k, c + c_k  # paper V: element-wise addition
            decoder = network.decoder
            previous = h.new_zeros(1, STEP_DIM)  # the "go" input
            role = _served_role(network, 1)
            state, out = (h, c), []
            for _ in range(n_steps):
                top, state = decoder.lstm(_with_role(previous, role), state)
                previous = decoder.project(top)  # (1, 360)
                out.append(previous)
            return torch.cat(out).numpy()  # (n_steps, 360)

    def last_steps(self, requests: Sequence[StepRequest]) -> np.ndarray:
        """(B, 360): for each request, step `n_steps` of its window, all in one network call.

        A live service's steps: many conversations each need the next step of their own
        window (paper V: one 0.4 s step per word, 7 per window). On a CPU one step costs
        mostly the fixed overhead of each LSTM-cell call, not its arithmetic, so the requests
        run as one batch: the masked encoders take each row's own number of words (and
        speaker steps), the decoder runs the longest request's steps and each row's step is
        read where it ends. A request with a `cache` (EncoderCache) encodes only the words and
        speaker steps its window's earlier steps have not: one word per speaking step instead
        of up to 7. Row i equals ``first_steps(*requests[i])[-1]`` (up to float rounding).
        Other networks and attention variants run one request at a time.
        """
        if not requests:
            return np.empty((0, STEP_DIM), dtype=np.float32)
        for r in requests:
            if not 1 <= r.n_steps <= MAX_STEPS:
                raise InputError(f"a step request asks for step {r.n_steps} of a window of "
                                 f"{MAX_STEPS}")
        network = self.network
        if type(network) not in (SpeakingModel, ListeningModel) or _reads_whole_window(network):
            return np.stack([self.first_steps(r.words, r.n_steps, r.speaker_steps,
                                              r.step_mask)[-1] for r in requests])
        b = len(requests)
        caches = [r.cache for r in requests]
        with torch.inference_mode():
            words = [self.vocabulary.window(r.words)[0][:len(r.words)] for r in requests]
            h, c = self._encode(network.text_encoder, "text", words, caches)
            if self.kind == LISTENING:
                steps = []
                for r in requests:
                    if r.speaker_steps is None or r.step_mask is None:
                        raise InputError("the listening model needs the speaker's steps and "
                                         "mask")
                    valid = np.asarray(r.step_mask, bool)
                    all_steps = np.asarray(r.speaker_steps, np.float32).reshape(MAX_STEPS,
                                                                                STEP_DIM)
                    steps.append(all_steps[:int(valid.sum())])
                h_k, c_k = self._encode(network.keypoint_encoder, "keypoints", steps, caches)
                h, c = h + h_k, c + c_k  # paper V: element-wise addition
            # the decoder, longest request first: the rows still running are a prefix
            wanted = np.array([r.n_steps for r in requests])
            order = np.argsort(-wanted, kind="stable")
            ends = wanted[order]
            index = torch.from_numpy(order)
            if network.config.num_layers == 1:
                return self._decode_fused(h[0, index], c[0, index], ends, order)
            state = (h[:, index], c[:, index])
            previous = h.new_zeros(b, STEP_DIM)  # the "go" input
            role = _served_role(network, b)
            out = np.empty((b, STEP_DIM), dtype=np.float32)
            for t in range(int(ends[0])):
                running = int((ends > t).sum())
                if running < previous.shape[0]:
                    previous = previous[:running]
                    state = (state[0][:, :running], state[1][:, :running])
                top, state = network.decoder.lstm(_with_role(previous, role), state)
                previous = network.decoder.project(top)  # (running, 360)
                done = np.flatnonzero(ends[:running] == t + 1)
                out[order[done]] = previous[done].numpy()
            return out

    def _decode_fused(self, h: torch.Tensor, c: torch.Tensor, ends: np.ndarray,
                      order: np.ndarray) -> np.ndarray:
        """The one-layer decoder's steps, each row's output read at step ends[i].

        The decoder's next input is its own projected output (paper V), so its input term
        is linear in the previous hidden state: W_ih (W_p h + b_p) + W_hh h + b =
        (W_ih W_p + W_hh) h + (W_ih b_p + b). One (4H, H) product per step instead of the
        cell's two and the projection, which only the steps read out still need.
        h, c (B, H), rows sorted by `ends` (descending) -> (B, 360) in the requests' order.
        """
        w_first, b_first, w_next, b_next = self._fused_decoder()
        project = self.network.decoder.project
        out = np.empty((h.shape[0], STEP_DIM), dtype=np.float32)
        for t in range(int(ends[0])):
            running = int((ends > t).sum())
            h, c = h[:running], c[:running]
            gates = F.linear(h, w_first, b_first) if t == 0 else F.linear(h, w_next, b_next)
            i, f, g, o = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            done = np.flatnonzero(ends[:running] == t + 1)
            if done.size:
                out[order[done]] = project(h[torch.from_numpy(done)]).numpy()
        return out

    def _fused_decoder(self) -> tuple[torch.Tensor, ...]:
        """(W_hh, b) for the first step (its input is the zero "go" step) and the fused
        (W_ih W_p + W_hh, W_ih b_p + b) for the others; made once (a served network is
        read-only)."""
        fused = getattr(self, "_fused", None)
        if fused is None:
            cell = self.network.decoder.lstm.cells[0]
            project = self.network.decoder.project
            with torch.inference_mode():
                bias = cell.bias_ih + cell.bias_hh
                w_step = cell.weight_ih[:, :STEP_DIM]  # (4H, S): the previous step's input
                role = _served_role(self.network, 1)
                if role is not None:  # a constant input: W_role r joins the bias
                    bias = bias + cell.weight_ih[:, STEP_DIM:] @ role[0]
                fused = (cell.weight_hh.detach().clone(), bias.clone(),
                         w_step @ project.weight + cell.weight_hh,
                         w_step @ project.bias + bias)
            self._fused = fused
        return fused

    def _encode(self, encoder: nn.Module, name: str, inputs: Sequence[np.ndarray],
                caches: Sequence[EncoderCache | None]) -> tuple[torch.Tensor, torch.Tensor]:
        """Rows of inputs (n_i, D), valid elements only -> the encoder's final (h, c), each
        (N, B, H), in one batched call over what each row's cache does not hold yet."""
        config = self.network.config
        b = len(inputs)
        owner = id(self.network)
        kept = [cache.prefix(owner, name, x) if cache is not None else 0
                for x, cache in zip(inputs, caches, strict=True)]
        h0 = torch.zeros(config.num_layers, b, config.hidden_size)
        c0 = torch.zeros_like(h0)
        for i, (k, cache) in enumerate(zip(kept, caches, strict=True)):
            if k:
                assert cache is not None
                h0[:, i], c0[:, i] = cache.state(name, k)
        new = [len(x) - k for x, k in zip(inputs, kept, strict=True)]
        width = max(new)
        if width == 0:
            return h0, c0
        x = np.zeros((b, width, encoder.layers[0].input_size), np.float32)
        mask = np.zeros((b, width), dtype=bool)
        for i, (row, k, n) in enumerate(zip(inputs, kept, new, strict=True)):
            x[i, :n], mask[i, :n] = row[k:], True
        h_all, c_all = encoder.states(torch.from_numpy(x), torch.from_numpy(mask), (h0, c0))
        for i, (row, k, n, cache) in enumerate(zip(inputs, kept, new, caches, strict=True)):
            if cache is not None and n:
                cache.store(name, row, k, h_all[:n, :, i].clone(), c_all[:n, :, i].clone())
        return h_all[-1], c_all[-1]

    def generate(self, word_vectors: np.ndarray, word_mask: np.ndarray,
                 speaker_steps: np.ndarray | None = None,
                 step_mask: np.ndarray | None = None) -> np.ndarray:
        """(7, 360) word vectors + (7,) mask [+ speaker steps and mask] -> (7, 360) steps."""
        w = torch.as_tensor(np.asarray(word_vectors, np.float32).reshape(1, MAX_STEPS, WORD_DIM))
        m = torch.as_tensor(np.asarray(word_mask, bool).reshape(1, MAX_STEPS))
        if self.kind == LISTENING:
            if speaker_steps is None or step_mask is None:
                raise InputError("the listening model needs the speaker's steps and step mask")
            s = torch.as_tensor(np.asarray(speaker_steps, np.float32).reshape(
                1, MAX_STEPS, STEP_DIM))
            sm = torch.as_tensor(np.asarray(step_mask, bool).reshape(1, MAX_STEPS))
            out = self.network.generate(w, m, s, sm)
        else:
            out = self.network.generate(w, m)
        return out[0].numpy()  # (7, 360)

    def speak(self, words: Sequence[str]) -> GeneratedMotion:
        """Words -> the speaker's motion, one 0.4 s step per word, 7 words per window (V)."""
        if self.kind != SPEAKING:
            raise ConfigError(f"speaking needs a speaking model, this one is {self.kind}")
        if not words:
            raise InputError("nothing to say: the text holds no words")
        chunks = []
        for i in range(0, len(words), MAX_STEPS):
            window = list(words[i:i + MAX_STEPS])
            chunks.append(unpack_steps(self.window(window), np.arange(MAX_STEPS) < len(window)))
        features = np.concatenate(chunks).reshape(-1, FRAME_DIM)
        timed = tuple((w, i * SECONDS_PER_STEP, (i + 1) * SECONDS_PER_STEP)
                      for i, w in enumerate(words))
        return GeneratedMotion(features, self.vectors(features), timed)

    def listen(self, speaker_features: np.ndarray, words: Sequence[str],
               word_starts_s: Sequence[float] | None = None,
               word_ends_s: Sequence[float] | None = None) -> GeneratedMotion:
        """The speaker's (T, 36) features + words -> the listener's motion over the same T frames.

        70-frame windows from the first frame; each takes the (at most 7) words whose midpoint
        lies inside it, as the samples stage does. Without start times, words follow each other
        one per 0.4 s step from 0; without end times a word lasts until the next one starts, at
        most 0.4 s.
        """
        if self.kind != LISTENING:
            raise ConfigError(f"listening needs a listening model, this one is {self.kind}")
        frames = np.asarray(speaker_features, np.float32).reshape(-1, FRAME_DIM)
        if word_starts_s is None:
            starts = np.arange(len(words)) * SECONDS_PER_STEP
        else:
            starts = np.asarray(word_starts_s, dtype=np.float64)
            if starts.shape != (len(words),) or not np.isfinite(starts).all():
                raise InputError(f"word_starts_s must give one finite time per word: "
                                 f"{len(words)} words, {starts.shape[0]} times")
            if np.any(np.diff(starts) < 0):
                raise InputError("word_starts_s must not decrease (words in spoken order)")
        if word_ends_s is not None:
            ends = np.asarray(word_ends_s, dtype=np.float64)
            if ends.shape != starts.shape or np.any(ends < starts):
                raise InputError("word_ends_s must give one time per word, none before its start")
        else:
            ends = np.append(starts[1:], starts[-1] + SECONDS_PER_STEP) if len(words) else starts
            ends = np.minimum(ends, starts + SECONDS_PER_STEP)
        midpoints = (starts + ends) / 2
        predicted = []
        for lo in range(0, len(frames), WINDOW_FRAMES):
            hi = min(lo + WINDOW_FRAMES, len(frames))
            steps, step_mask = pack_steps(frames[lo:hi])
            chosen = words_in_window(midpoints, lo, int(step_mask.sum()))[:MAX_STEPS]
            out = self.window([words[i] for i in chosen], steps, step_mask)
            predicted.append(unpack_steps(out, step_mask)[: hi - lo])
        features = np.concatenate(predicted)
        timed = tuple((w, float(s), float(e)) for w, s, e in zip(words, starts, ends,
                                                                   strict=True))
        return GeneratedMotion(features, self.vectors(features), timed)

    def vectors(self, features: np.ndarray) -> np.ndarray:
        return frames_to_vectors(features, self.card.method, self.card.stats)

    # --- persistence: the pyfunc's artifacts ---------------------------------------------------

    def save(self, folder: Path) -> dict[str, str]:
        """Write network, vocabulary and card into `folder`; the artifact paths by name."""
        folder.mkdir(parents=True, exist_ok=True)
        network = folder / "network.pt"
        torch.save({"config": asdict(self.card.network), "state": self.network.state_dict()},
                   network)
        vocabulary = self.vocabulary.save(folder / "vocabulary.npz")
        card = folder / "card.json"
        card.write_text(json.dumps(self.card.to_json(), indent=2, sort_keys=True))
        return {NETWORK: str(network), VOCABULARY: str(vocabulary), CARD: str(card)}

    @classmethod
    def load(cls, artifacts: dict[str, str]) -> MotionGenerator:
        card = ModelCard.from_json(json.loads(Path(artifacts[CARD]).read_text()))
        saved = torch.load(artifacts[NETWORK], weights_only=True)
        network = build_model(card.kind, Seq2SeqConfig(**saved["config"]))
        network.load_state_dict(saved["state"])
        return cls(network, Vocabulary.load(artifacts[VOCABULARY]), card)


# ---------------------------------------------------------------------------------------------
# From the data root (at training time)


def word_model_of(settings: Settings, show: str, kind: str, method: str) -> str:
    """The id of the word model the show's `kind`/`method` samples were built with."""
    ids = io.scan("samples", settings).filter(
        (pl.col("show") == show) & (pl.col("method") == method) & (pl.col("kind") == kind)
    ).select("word_model_id").unique().collect().get_column("word_model_id").to_list()
    if len(ids) != 1:
        raise InputError(f"expected one word model among the {show!r} {kind} {method} samples, "
                         f"found {ids}; rebuild the samples (build_samples)")
    return ids[0]


def global_stats(settings: Settings, show: str) -> GlobalStats | None:
    """The show's newest global-normalisation statistics, or None when there are none."""
    rows = io.read("normalization_stats", settings, show=show)
    if rows.height == 0:
        return None
    row = rows.sort("created_at").row(-1, named=True)
    return GlobalStats(k_min=tuple(row["k_min"]), k_max=tuple(row["k_max"]))


def generator_for(settings: Settings, network: nn.Module, show: str, kind: str, method: str,
                  dataset_fingerprint: str = "") -> MotionGenerator:
    """A trained network with the vocabulary and statistics of the data it was trained on."""
    word_model_id = word_model_of(settings, show, kind, method)
    # files.local: fetched from an object-store root when this machine has no copy
    folder = files.local(settings, layout.models_dir(settings, layout.WORD_VECTORS_DIR,
                                                     word_model_id))
    vocabulary = Vocabulary.from_lookup(load_word_lookup(read_word_model(folder)))
    stats = global_stats(settings, show) if method == GLOBAL else None
    card = ModelCard(kind=kind, method=method, show=show, network=network.config, stats=stats,
                     word_model_id=word_model_id, dataset_fingerprint=dataset_fingerprint)
    return MotionGenerator(network, vocabulary, card)


def pepper_timeline(vectors: np.ndarray, key_every: int = 10) -> dict[str, Any]:
    """Unit vectors (T, 12, 3) -> Pepper's angleInterpolation arguments within its limits."""
    return build_timeline(retarget(vectors).angles, TimelineConfig(key_every=key_every)).to_json()


# ---------------------------------------------------------------------------------------------
# The MLflow pyfunc


def _column(model_input: Any, name: str, row: int) -> Any:
    value = model_input[name].iloc[row] if name in model_input else None
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return None
    return value


class GestureModel(mlflow.pyfunc.PythonModel):
    """MLflow pyfunc: rows of text (+ speaker keypoints) -> motion + Pepper timeline."""

    def load_context(self, context: Any) -> None:
        self.generator = MotionGenerator.load(context.artifacts)

    # `pd.DataFrame` is the one hint MLflow neither turns into a schema (the logged signature
    # stays the schema) nor warns about at class definition, once in every process.
    def predict(self, context: Any, model_input: pd.DataFrame,
                params: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        key_every = int((params or {}).get("key_every", 10))
        return [self.predict_row(model_input, i, key_every) for i in range(len(model_input))]

    def predict_row(self, model_input: Any, row: int, key_every: int) -> dict[str, Any]:
        generator = self.generator
        text = _column(model_input, "text", row)
        words = text_words(str(text or ""))
        if generator.kind == SPEAKING:
            motion = generator.speak(words)
        else:
            keypoints = _column(model_input, "speaker_keypoints", row)
            if keypoints is None:
                raise InputError(f"row {row}: the listening model needs `speaker_keypoints`, "
                                 "the speaker's (T, 12, 3) keypoints at 25 fps")
            k = np.array([np.stack(list(frame)) for frame in keypoints], dtype=np.float64)
            starts = _column(model_input, "word_starts_s", row)
            features = keypoints_to_features(k, generator.card.method, generator.card.stats)
            motion = generator.listen(features, words,
                                      None if starts is None else list(starts))
        return {
            "kind": generator.kind,
            "fps": FPS,
            "n_frames": int(motion.vectors.shape[0]),
            "words": [{"word": w, "start_s": s, "end_s": e} for w, s, e in motion.words],
            "keypoints": np.round(motion.keypoints, 5).tolist(),
            "pepper_timeline": pepper_timeline(motion.vectors, key_every),
        }

    @property
    def network(self) -> nn.Module:
        return self.generator.network


EXAMPLE_TEXT = "so tell me about the big show"


def input_example(kind: str) -> Any:
    """The input example logged with the model (and a test's request body)."""
    import pandas as pd

    row: dict[str, Any] = {"text": EXAMPLE_TEXT}
    if kind == LISTENING:
        from tasks.gesture.normalize import vectors_to_coordinates as to_xyz

        rest = np.zeros((N_KEYPOINTS, 3))
        rest[1:, 2] = 1.0  # every bone pointing up: a simple upright pose
        frames = np.repeat(to_xyz(rest)[None], 2 * FRAMES_PER_STEP, axis=0)
        row["speaker_keypoints"] = np.round(frames, 4).tolist()
    return pd.DataFrame([row])


def _signature(kind: str, example_output: list[dict[str, Any]]):
    from mlflow.models import infer_signature
    from mlflow.types.schema import Array, ColSpec, ParamSchema, ParamSpec, Schema

    columns = [ColSpec("string", "text")]
    if kind == LISTENING:
        columns += [ColSpec(Array(Array(Array("double"))), "speaker_keypoints"),
                    ColSpec(Array("double"), "word_starts_s", required=False)]
    params = ParamSchema([ParamSpec("key_every", "long", 10)])
    output = infer_signature(model_output=example_output).outputs
    from mlflow.models import ModelSignature

    return ModelSignature(inputs=Schema(columns), outputs=output, params=params)


def _requirements() -> list[str]:
    try:
        ours = f"gesturebot=={version('gesturebot')}"
    except PackageNotFoundError:  # running from a checkout that is not installed
        ours = "gesturebot"
    pins = [ours, f"torch=={torch.__version__.split('+')[0]}", f"numpy=={np.__version__}"]
    for package in ("scipy", "pandas", "polars", "pyarrow", "deltalake", "prefect"):
        try:
            pins.append(f"{package}=={version(package)}")
        except PackageNotFoundError:
            continue
    return pins


def describe(card: ModelCard) -> str:
    """The model version's description (shown in the MLflow UI)."""
    what = ("the speaker's words -> the speaker's body motion" if card.kind == SPEAKING else
            "the speaker's words and motion -> the listener's body motion")
    return (f"gesturebot {card.kind} model (Hua et al., seq2seq LSTM, paper V): {what}, plus a "
            f"Pepper angleInterpolation timeline. Trained on show {card.show!r}, "
            f"{card.method} normalisation, word model {card.word_model_id or '-'}, samples "
            f"fingerprint {card.dataset_fingerprint[:12] or '-'}. Input: `text`"
            + (", `speaker_keypoints` (T, 12, 3) at 25 fps, optional `word_starts_s`"
               if card.kind == LISTENING else "")
            + "; output: `keypoints` (T, 12, 3), `pepper_timeline`, `words`, `fps`.")


def log_served_model(generator: MotionGenerator, name: str) -> Any:
    """Log `generator` as a pyfunc model named `name` in the active run; its ModelInfo."""
    example = input_example(generator.kind)
    model = GestureModel()
    model.generator = generator
    example_output = model.predict(None, example)
    with tempfile.TemporaryDirectory(prefix="gesturebot-served-") as folder:
        artifacts = generator.save(Path(folder))
        return mlflow.pyfunc.log_model(
            name=name, python_model=model, artifacts=artifacts,
            signature=_signature(generator.kind, example_output), input_example=example,
            pip_requirements=_requirements(),
            metadata={"gesturebot_card": generator.card.to_json()},
        )


def load_network(model_uri: str) -> nn.Module:
    """The torch network of a logged model: a served (pyfunc) model or a plain mlflow.pytorch one.

    Plain mlflow.pytorch models are what registries held before served models; they still load.
    """
    from mlflow.models import get_model_info

    if "pytorch" in get_model_info(model_uri).flavors:
        import mlflow.pytorch

        return mlflow.pytorch.load_model(model_uri)
    return load_generator(model_uri).network


def load_generator(model_uri: str) -> MotionGenerator:
    """The MotionGenerator inside a served model (what `gesturebot serve` runs)."""
    python_model = mlflow.pyfunc.load_model(model_uri).unwrap_python_model()
    if not isinstance(python_model, GestureModel):
        raise InputError(f"{model_uri} is not a gesturebot served model (it is "
                         f"{type(python_model).__name__}): re-train it with this version")
    return python_model.generator
